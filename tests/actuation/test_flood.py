"""Actuation keeps its 50 Hz beat and its boards while a flood of malformed messages arrives:
real router, the twin's boards in their own process, actuation as its own process, flooder
processes on loopback (bounded in rate and time, stopped by themselves)."""
import pytest

from morpheus.bench.flood import measure


@pytest.mark.timeout(240)
def test_a_flood_of_malformed_messages_keeps_the_ticks_and_loses_no_board():
    # Only actuation's own inputs: every message sent is one it must deal with.
    figures = measure(seconds=8.0, quiet_seconds=2.0, rate=16000.0, flooders=2, every_key=False)
    assert figures["flood_msgs_per_s"] >= 10_000, (
        f"the flood did not reach 10,000 msg/s at actuation, so it proves nothing: {figures}")
    # At most one of the ~400 ticks may be missed. A fresh-clone CI run on this 2-core VM missed
    # exactly one (15,400 msg/s, jitter p99 8.6 ms); the same test passed in the other 2 full
    # runs that day. actuation already runs its loop at a 0.5 ms GIL switch interval and asks
    # for SCHED_FIFO, so a single >20 ms stall is the VM's scheduler. Work in the callbacks (the
    # regression this guards against) misses ticks by the dozen.
    assert figures["missed_ticks"] <= 1, figures
    assert figures["boards_lost"] == 0 and figures["ticks_boards_down"] == 0, figures
    # Every malformed message that reached actuation was either decoded and rejected, or cut off
    # unread by the rate limit: none was taken for a frame.
    assert figures["rejected"] > 0 and figures["rate_limited"] > 0, figures
