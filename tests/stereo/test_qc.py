"""Small pure helpers of the pipeline steps."""

from __future__ import annotations

from phenofuse.pipeline.steps import _ears_qc, _stereo_qc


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
    code, msg = _stereo_qc("disparity_range_widened:96->128", p, 1.6)
    assert code == "disparity_range_widened" and msg.startswith("disparity range 96 -> 128 px")
    code, msg = _stereo_qc("disparity_range_clamped:96->80", p, 1.6)
    assert code == "disparity_range_clamped" and "lower the binning" in msg
    # an unknown flag keeps its text as the message
    assert _stereo_qc("new_flag:1->2", p, 1.6) == ("new_flag:1", "new_flag:1->2")


def test_ears_qc_flags_get_a_code_and_a_message():
    code, msg = _ears_qc("ear_masks_rejected:2", 1.3)
    assert code == "ear_masks_rejected" and msg.startswith("2 detected ears") and "counted" in msg
    assert _ears_qc("ear_masks_rejected:1", 1.3)[1].startswith("1 detected ear got no")
    code, msg = _ears_qc("ear_distance_default:no_stereo", 1.3)
    assert code == "ear_distance_default" and "no stereo depth" in msg and "1.3 m" in msg
    code, msg = _ears_qc("ear_bit_depth_guessed:12", 1.3)
    assert code == "ear_bit_depth_guessed" and "12 bits" in msg
