"""`morpheus perform` (and so `make demo`) into a folder that holds a performance: the earlier one
is kept under earlier/, so the recorder, which never writes over a recording, can record again."""
from morpheus.perform.outputs import PERFORMANCE_FILES, keep_earlier_performance


def test_a_second_performance_keeps_the_first_under_earlier(tmp_path):
    assert keep_earlier_performance(tmp_path) is None  # nothing there yet: nothing moves
    (tmp_path / "notes.txt").write_text("mine")
    for name in PERFORMANCE_FILES:
        (tmp_path / name).write_text(f"first {name}")
    first = keep_earlier_performance(tmp_path)
    assert first.parent == tmp_path / "earlier"
    for name in PERFORMANCE_FILES:
        assert not (tmp_path / name).exists()
        assert (first / name).read_text() == f"first {name}"
    assert (tmp_path / "notes.txt").read_text() == "mine"  # not the performance's: it stays
    (tmp_path / "session.mcap").write_text("second")  # recorded within the same second
    second = keep_earlier_performance(tmp_path)
    assert second != first and (second / "session.mcap").read_text() == "second"
    assert (first / "session.mcap").read_text() == "first session.mcap"
