"""The pure 50 Hz core: timelines, interpolation, lag, latest-wins, limits, watchdog, e-stop, life."""
import numpy as np
import pytest

from services.actuation.config import ActuationConfig
from services.actuation.core import ActuationCore
from services.actuation.motion import NS, Limiter, Utterance
from services.actuation.ticker import Ticker
from shared.messages import Estop, FacePosition, MotorFrame
from shared.robot_spec import load_spec

SPEC = load_spec()
T0 = 1_700_000_000 * NS
TICK = NS // 50


def core(**kw) -> ActuationCore:
    return ActuationCore(SPEC, ActuationConfig(**kw))


def frame(ids, values, **kw) -> MotorFrame:
    return MotorFrame(kw.pop("utterance_id", "u"), kw.pop("frame_index", 0),
                      np.array(ids, np.uint16), np.array(values, np.float32), **kw)


def raw_of(c: ActuationCore, out, mid: int) -> float:
    return float(out.raw[c.index[mid]])


def test_starts_at_the_start_pose():
    c = core()
    out = c.tick(T0)
    assert np.allclose(out.raw, [m.start for m in SPEC.motors], atol=1.0) or out.mode == "watchdog"
    expr = [c.index[i] for i in SPEC.expression_ids]
    assert np.allclose(out.raw[expr], [SPEC.motor(i).start for i in SPEC.expression_ids])


def test_30fps_frames_are_interpolated_to_the_50hz_tick_with_lag_compensation():
    c = core(servo_lag_s=0.04, max_speed_raw_s=1e6, max_accel_raw_s2=1e9)
    t0 = T0 + NS  # the utterance starts 1 s from now
    for k in range(31):  # motor 3 ramps from 0 to 1 over one second at 30 fps
        assert c.on_motor_frame(frame([3], [k / 30], frame_index=k, t0_ns=t0, final=k == 30),
                                T0) is None
    m = SPEC.motor(3)
    for n in range(5, 40):
        now = t0 + n * TICK - int(0.04 * NS)  # the loop sends 40 ms ahead of the timeline
        out = c.tick(now)
        expected = m.lower + (n * 0.02) * (m.upper - m.lower)  # linear between 30 fps frames
        assert raw_of(c, out, 3) == pytest.approx(expected, abs=0.5), n
        assert out.frame_time_s == pytest.approx(n * 0.02, abs=1e-6)
        assert out.utterance_id == "u"


def test_utterance_interpolation_between_frames_is_linear():
    u = Utterance("u", 0, 30.0)
    u.add(0, {1: 0.0}, False)
    u.add(NS // 30, {1: 0.3}, False)
    assert u.sample(NS // 60)[1] == pytest.approx(0.15)
    assert u.sample(10 * NS)[1] == pytest.approx(0.3)  # held past the end
    assert u.sample(-1) is None


def test_live_frames_are_latest_wins():
    c = core(max_speed_raw_s=1e6, max_accel_raw_s2=1e9)
    c.on_motor_frame(frame([3], [1.0], live=True, stamp_ns=T0 + 2), T0 + 5)
    c.on_motor_frame(frame([3], [0.0], live=True, stamp_ns=T0 + 1), T0 + 5)  # older: dropped
    out = c.tick(T0 + 10)
    assert raw_of(c, out, 3) == pytest.approx(SPEC.motor(3).upper)


def test_downward_ranges_and_soft_margins_are_respected():
    c = core(soft_margin_raw=50, max_speed_raw_s=1e6, max_accel_raw_s2=1e9)
    m1 = SPEC.motor(1)  # lower 1800 -> upper 1400: runs downwards
    c.on_motor_frame(frame([1], [1.0], live=True, stamp_ns=T0), T0)
    out = c.tick(T0)
    assert raw_of(c, out, 1) == pytest.approx(m1.upper + 50)  # 1450, inside 1400..1800
    c.on_motor_frame(frame([1], [0.0], live=True, stamp_ns=T0 + TICK), T0 + TICK)
    out = c.tick(T0 + TICK)
    assert raw_of(c, out, 1) == pytest.approx(m1.lower - 50)


def test_speed_and_acceleration_limits_bound_every_step_without_overshoot():
    lim = Limiter(np.array([0.0]), np.array([1000.0]), 20000.0)
    pos = [0.0]
    for _ in range(200):
        pos.append(lim.step(np.array([800.0]), 0.02)[0])
    vel = np.diff(pos) / 0.02  # what the servo is actually asked to do, step by step
    assert np.all(np.abs(vel) <= 1000.0 + 1e-9)
    assert np.all(np.abs(np.diff(np.r_[0.0, vel])) <= 20000.0 * 0.02 + 1e-6)
    assert max(pos) <= 800.0 and pos[-1] == pytest.approx(800.0)


@pytest.mark.parametrize("bad, reason", [
    (frame([3], [np.nan], live=True, stamp_ns=T0), "nan"),
    (frame([3], [1.5], live=True, stamp_ns=T0), "out_of_range"),
    (frame([3], [-0.1], live=True, stamp_ns=T0), "out_of_range"),
    (frame([99], [0.5], live=True, stamp_ns=T0), "unknown_motor"),
    (frame([3, 4], [0.5], live=True, stamp_ns=T0), "wrong_length"),
    (frame([3], [0.5], live=True, stamp_ns=T0 - 2 * NS), "stale"),
    (frame([3], [0.5], t0_ns=T0 - 2 * NS), "stale"),
])
def test_bad_frames_are_rejected_counted_and_the_last_good_target_kept(bad, reason):
    c = core(max_speed_raw_s=1e6, max_accel_raw_s2=1e9)
    c.on_motor_frame(frame([3], [0.25], live=True, stamp_ns=T0), T0)
    good = raw_of(c, c.tick(T0), 3)
    assert c.on_motor_frame(bad, T0 + 1) == reason
    assert c.rejected[reason] == 1
    assert raw_of(c, c.tick(T0 + TICK), 3) == good


def test_watchdog_eases_to_the_start_pose_when_frames_stop():
    c = core(watchdog_s=0.2, watchdog_speed_raw_s=500, max_accel_raw_s2=1e9)
    c.on_motor_frame(frame([3], [1.0], live=True, stamp_ns=T0), T0)
    t = T0
    for _ in range(50):
        out = c.tick(t)
        t += TICK
    assert out.mode == "watchdog"
    raws = []
    for _ in range(100):
        out = c.tick(t)
        raws.append(raw_of(c, out, 3))
        t += TICK
    assert np.all(np.abs(np.diff(raws)) <= 500 * 0.02 + 1e-9)  # eased, not jumped
    assert raws[-1] == pytest.approx(SPEC.motor(3).start)


def test_estop_holds_on_the_next_tick_and_release_resumes_without_a_jump():
    c = core()
    t = T0
    for _ in range(10):
        c.on_motor_frame(frame([3], [1.0], live=True, stamp_ns=t), t)
        out = c.tick(t)
        t += TICK
    moving = raw_of(c, out, 3)
    c.on_estop(Estop(stop=True, source="test"))
    held = c.tick(t)
    assert held.mode == "estop" and raw_of(c, held, 3) == moving
    for _ in range(5):
        t += TICK
        c.on_motor_frame(frame([3], [1.0], live=True, stamp_ns=t), t)
        assert raw_of(c, c.tick(t), 3) == moving
    c.on_estop(Estop(stop=False, source="test"))
    t += TICK
    out = c.tick(t)
    assert abs(raw_of(c, out, 3) - moving) <= 4000 * 0.02
    c.on_estop(Estop(stop=True, cut_pulses=True))
    assert c.tick(t + TICK).mode == "cut"


def test_gaze_follows_the_face_and_idles_without_one():
    c = core(max_speed_raw_s=1e5, max_accel_raw_s2=1e9, micro_saccade=0.0)
    gx = SPEC.motor(24)
    t = T0
    c.on_face(FacePosition(True, cx=0.9, cy=0.5, size=0.2), t)
    for _ in range(50):
        out = c.tick(t)
        t += TICK
    expected = gx.denormalize(gx.start_norm + 0.8 * 0.4)
    assert raw_of(c, out, 24) == pytest.approx(expected, abs=2.0)
    neck = raw_of(c, out, 31)
    assert neck != SPEC.motor(31).start  # the neck turns too, more slowly
    seen = set()
    for _ in range(500):  # 10 s without a face: the eyes wander within the idle range
        t += TICK
        seen.add(round(raw_of(c, c.tick(t), 24)))
    assert len(seen) > 10


def test_blinks_when_idle_and_never_while_the_eyelids_are_commanded():
    c = core(blink_interval_s=0.5)
    lid = SPEC.motor(5)
    t, idle_min = T0, []
    for _ in range(400):
        idle_min.append(abs(raw_of(c, c.tick(t), 5) - lid.start))
        t += TICK
    assert max(idle_min) > 100  # at least one blink moved the lid well away from its start
    c2 = core(blink_interval_s=0.5)
    t, busy = T0, []
    for _ in range(400):
        c2.on_motor_frame(frame([5, 26], [lid.start_norm, SPEC.motor(26).start_norm],
                                live=True, stamp_ns=t), t)
        busy.append(abs(raw_of(c2, c2.tick(t), 5) - lid.start))
        t += TICK
    assert max(busy) < 1.0


def test_an_idle_blink_reopens_the_lids_as_fast_as_it_closed_them():
    c = core(blink_interval_s=0.5)
    lid = SPEC.motor(5)
    t, away = T0, []
    for _ in range(600):
        out = c.tick(t)
        assert out.mode == "watchdog"  # idle: nothing plays, so the watchdog's slow ease is on
        away.append(abs(raw_of(c, out, 5) - lid.start) > 50)
        t += TICK
    # each blink: the ticks the lid spends away from its start (closing, held, reopening)
    runs, n = [], 0
    for a in away:
        if a:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    assert len(runs) >= 2, runs
    # closing at the lid's speed limit takes ~0.15 s and the hold 0.08 s; reopening at the
    # watchdog's 600 raw/s would keep it away for ~1 s (50 ticks)
    assert max(runs) * TICK / NS < 0.5, runs


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, s):  # the fake clock's sleep: its time moves on at once, nothing waits
        self.t += s


def test_ticker_is_drift_free_and_counts_missed_ticks():
    clk = FakeClock()
    tk = Ticker(50.0, spin_s=0.0, clock=clk, sleep=clk.sleep)
    dues = []
    for _ in range(100):
        dues.append(tk.wait())
        clk.t += 0.007  # work that takes 7 ms does not shift the schedule
    assert dues[-1] == pytest.approx(99 * 0.02)
    assert tk.missed == 0
    clk.t += 0.065  # a stall: the slots at 2.00 and 2.02 s pass, 2.04 s runs (late)
    due = tk.wait()
    assert tk.missed == 2 and due == pytest.approx(2.04)
    assert due / 0.02 == pytest.approx(round(due / 0.02))  # still on the original grid
