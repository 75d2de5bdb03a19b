"""The stereo stage's qc flags become records with a code, a message and a fix."""

from __future__ import annotations

from phenofuse.qc import Qc
from phenofuse.stereo.qc import qc_record


def test_stereo_qc_flags_get_a_code_and_a_message():
    p = 0.4  # [stereo] leaf_angle_min_agreement
    q = qc_record("ground_distance:nominal", p, 1.6)
    assert q.code == "ground_distance" and "ground_fallback_distance_m (1.600 m)" in q.message
    q = qc_record("ground_distance:depth_p99", p, 1.74)
    assert q.code == "ground_distance" and "depth_p99" in q.message
    assert q.fix.startswith("set [stereo] ground_fallback_distance_m")
    q = qc_record("leaf_angle_noise_dominated:0.21", p, 1.6)
    assert q.code == "leaf_angle_noise_dominated" and "agree at 0.21" in q.message
    q = qc_record("leaf_angle_noise_dominated:nan", p, 1.6)
    assert q.message.startswith("too few neighbouring")
    assert qc_record("leaf_angle_unavailable", p, 1.6).code == "leaf_angle_unavailable"
    q = qc_record("disparity_range_widened:96->128", p, 1.6)
    assert q.code == "disparity_range_widened"
    assert q.message.startswith("disparity range 96 -> 128 px") and "num_disparities" in q.fix
    q = qc_record("disparity_range_clamped:96->80", p, 1.6)
    assert q.code == "disparity_range_clamped" and q.fix == "lower [stereo] binning"
    # an unknown flag keeps its text as the message
    assert qc_record("new_flag:1->2", p, 1.6) == Qc("new_flag:1", "new_flag:1->2")


def test_leaf_angle_flags_leave_the_heights_unflagged():
    """A leaf-angle flag concerns leaf_angle_mean only, and the platform's nominal ground is
    information: the heights of such a capture are used by the campaign analysis (they were
    all left out of the seasons preset's models at 1/8 resolution)."""
    from phenofuse.pipeline.worker import _trait_rows

    p = 0.4
    noisy = qc_record("leaf_angle_noise_dominated:0.21", p, 1.6)
    nominal = qc_record("ground_distance:nominal", p, 1.6)
    guessed = qc_record("ground_distance:depth_p99", p, 1.74)
    assert noisy.traits == ("leaf_angle_mean",) and Qc.from_dict(noisy.as_dict()) == noisy
    assert nominal.severity == "info" and "traits" not in nominal.as_dict()
    traits = [
        {"organ": "plant", "trait": t, "value": 1.0, "unit": "m", "method": "sgbm"}
        for t in ("height_p95", "leaf_angle_mean")
    ]
    marker = {"traits": traits, "qc": [noisy.as_dict(), nominal.as_dict()]}
    flags = {r["trait"]: r["qc"] for r in _trait_rows("stereo", marker, [])}
    assert flags == {"height_p95": "", "leaf_angle_mean": "leaf_angle_noise_dominated"}
    marker["qc"].append(guessed.as_dict())  # a guessed ground flags every height
    flags = {r["trait"]: r["qc"] for r in _trait_rows("stereo", marker, [("dup", "")])}
    assert flags == {
        "height_p95": "dup;ground_distance",
        "leaf_angle_mean": "dup;ground_distance;leaf_angle_noise_dominated",
    }
