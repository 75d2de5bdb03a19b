"""Small pure helpers of the pipeline steps."""

from __future__ import annotations

from phenofuse.pipeline.steps import _stereo_qc


def test_stereo_qc_flags_get_a_code_and_a_message():
    p = 0.4  # [stereo] leaf_angle_min_agreement
    code, msg = _stereo_qc("ground_distance:nominal", p, 1.6)
    assert code == "ground_distance" and "ground_fallback_distance_m (1.600 m)" in msg
    code, msg = _stereo_qc("ground_distance:depth_p99", p, 1.74)
    assert code == "ground_distance" and "depth_p99" in msg and "set [stereo]" in msg
    code, msg = _stereo_qc("leaf_angle_noise_dominated:0.21", p, 1.6)
    assert code == "leaf_angle_noise_dominated" and "agree at 0.21" in msg
    code, msg = _stereo_qc("leaf_angle_noise_dominated:nan", p, 1.6)
    assert code == "leaf_angle_noise_dominated" and msg.startswith("too few neighbouring")
    assert _stereo_qc("leaf_angle_unavailable", p, 1.6)[0] == "leaf_angle_unavailable"
    # flags without a message keep the former reason (value after '->' dropped)
    assert _stereo_qc("disparity_range_widened:96->128", p, 1.6) == (
        "disparity_range_widened:96",
        "disparity_range_widened:96->128",
    )
