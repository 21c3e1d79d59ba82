"""Fault injection, reduced (python -m lipsync.faults runs the full one: `make faults`).

The demo on 3 sentences is killed with SIGKILL (the whole process group) at 8 points spread
over the run and once while the cache restores it, rerun each time with the README's plain
command, and must end with the bytes of an uninterrupted run and nothing left over.
"""

from lipsync.faults import check_faults


def test_killed_runs_rerun_to_the_same_bytes_and_leave_nothing(tmp_path):
    summary = check_faults(tmp_path, sentences=3, preview_size=128, max_kills=8, restore_kills=("keyshapes",))
    print(summary)
    assert summary["kill_points"] >= 6, summary["kills"]
    assert summary["differing_outputs"] == []
    assert summary["leftovers"] == []
    assert summary["outputs_compared"] > 50
