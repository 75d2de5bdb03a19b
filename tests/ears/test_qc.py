"""The ear stage's qc flags become records with a code, a message and a fix."""

from __future__ import annotations

from phenofuse.ears.qc import qc_record


def test_ears_qc_flags_get_a_code_and_a_message():
    q = qc_record("ear_masks_rejected:2", 1.3)
    assert q.code == "ear_masks_rejected" and q.message.startswith("2 detected ears")
    assert "counted" in q.message
    assert qc_record("ear_masks_rejected:1", 1.3).message.startswith("1 detected ear got no")
    q = qc_record("ear_distance_default:no_stereo", 1.3)
    assert q.code == "ear_distance_default" and "no stereo depth" in q.message
    assert "1.3 m" in q.message
    q = qc_record("ear_bit_depth_guessed:12", 1.3)
    assert q.code == "ear_bit_depth_guessed" and "12 bits" in q.message and "bit_depth" in q.fix
