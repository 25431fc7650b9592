"""The console in a real headless chromium, against the real services on a real router: the page
loads with live streams, speaking a sentence moves the motor bars, STOP freezes them within 100 ms
of the click (and servo/state shows estop), a killed service shows as dead.

Screenshots (idle, speaking, e-stopped) go to $MORPHEUS_SCREENSHOTS (e.g. `docs`) when it is set,
else into the test's temporary folder."""
from __future__ import annotations

import os
import signal
import time
from collections import deque
from pathlib import Path

import pytest

from morpheus.launcher import SERVICE_ARGV
from shared.keys import Keys
from shared.messages import ServoState
from shared.robot_spec import load_spec
from tests.console.browser import chromium, missing
from tests.console.procs import Proc, get_json
from tests.support.fabric import REPO, client_session, free_port, in_process_router, wait_alive
from tests.support.wait import wait_until

pytestmark = pytest.mark.slow
if missing():
    pytest.skip(missing(), allow_module_level=True)

SPEC = load_spec()
KEYS = Keys(SPEC.robot_id)
SENTENCE = "Kids are sitting by the door, waiting for the rain to stop."
PIPELINE = ("actuation", "vision", "inverse", "audio2bs")  # started together once the twin is up
FREEZE_LIMIT_MS = 100.0
STILL_WINDOW_S = 1.0  # after STOP, the bars are watched this long for any change


def _service_args(name: str, twin_dir: Path) -> list[str]:
    args = list(SERVICE_ARGV[name])
    if name == "twin":
        args += ["--set", f"link_dir={twin_dir}", "--set",
                 f"ports_file={twin_dir / 'actuation-ports.toml'}"]
    elif name == "actuation":
        args += ["--config", str(twin_dir / "actuation-ports.toml")]
    return args


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("console")
    procs: dict[str, Proc] = {}
    with in_process_router() as endpoint, client_session(endpoint) as session:
        try:
            t = time.monotonic()
            procs["twin"] = Proc("twin", _service_args("twin", tmp), endpoint)
            wait_alive(session, KEYS.alive("twin"), 90, procs["twin"].proc)
            for name in PIPELINE:
                procs[name] = Proc(name, _service_args(name, tmp), endpoint)
            for name in PIPELINE:
                wait_alive(session, KEYS.alive(name), 120, procs[name].proc)
            port = free_port()
            procs["console"] = Proc("console", [
                "-m", "morpheus", "console", "--connect", endpoint, "--port", str(port),
                "--recordings", str(tmp / "recordings")], endpoint)
            url = f"http://127.0.0.1:{port}/"
            wait_until(lambda: (get_json(url + "api/state") or {}).get("connected"), 30,
                       "the console never connected to the router",
                       show=lambda _: procs["console"].output())
            print(f"deployment and console up in {time.monotonic() - t:.1f} s")
            yield {"url": url, "session": session, "procs": procs, "tmp": tmp}
        except BaseException:
            for p in procs.values():
                print(p.output())
            raise
        finally:
            for p in reversed(list(procs.values())):
                p.stop()


@pytest.fixture(scope="module")
def browser(deployment):
    driver = chromium()
    try:
        t = time.monotonic()
        driver.get(deployment["url"])
        deployment["page_open_s"] = time.monotonic() - t
        yield driver
    finally:
        driver.quit()


def js(driver, expr: str):
    return driver.execute_script(f"return {expr};")


def screenshot(driver, name: str, tmp: Path) -> Path:
    """The whole page (not only the window), through the DevTools protocol."""
    import base64

    folder = os.environ.get("MORPHEUS_SCREENSHOTS")
    out = (REPO / folder if folder and not Path(folder).is_absolute() else Path(folder or tmp))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"console-{name}.png"
    size = driver.execute_cdp_cmd("Page.getLayoutMetrics", {})["cssContentSize"]
    shot = driver.execute_cdp_cmd("Page.captureScreenshot", {
        "format": "png", "captureBeyondViewport": True,
        "clip": {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1}})
    path.write_bytes(base64.b64decode(shot["data"]))
    return path


def health_state(driver, service: str):
    return js(driver, f"(morpheus.health() && morpheus.health().services[{service!r}] || "
                      f"{{}}).state")


def speak(driver, text: str = SENTENCE, emotion: str = "happy") -> str:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    box = driver.find_element(By.ID, "text")
    box.clear()
    box.send_keys(text)
    Select(driver.find_element(By.ID, "emotion")).select_by_visible_text(emotion)
    driver.find_element(By.ID, "speak").click()
    return wait_until(lambda: driver.find_element(By.ID, "speak-status").text, 30,
                      "the page never confirmed the utterance was sent",
                      until=lambda s: s.startswith("sent") or "error" in s.lower())


def wait_bars_moving(driver, changes: int = 10, timeout: float = 30) -> int:
    start = js(driver, "morpheus.metrics.barChanges")
    return wait_until(lambda: js(driver, "morpheus.metrics.barChanges") - start, timeout,
                      f"the motor bars did not change {changes} times after speaking",
                      until=lambda n: n >= changes,
                      show=lambda n: f"{n} changes; mode {js(driver, 'morpheus.mode()')}")


def test_the_page_loads_with_live_camera_motors_and_every_service_alive(deployment, browser):
    url_ms = js(browser, "performance.getEntriesByType('navigation')[0].loadEventEnd")
    wait_until(lambda: js(browser, "morpheus.metrics.firstServoAt"), 20,
               "no servo/state reached the page's motor bars")
    wait_until(lambda: js(browser, "morpheus.metrics.firstCameraAt"), 20,
               "no camera frame reached the page")
    for name in ("twin", *PIPELINE):
        wait_until(lambda: health_state(browser, name), 10, f"{name} is not shown alive",
                   until=lambda s: s == "alive")
    wait_until(lambda: js(browser, "document.getElementById('camera-info').textContent"), 20,
               "the page never drew MediaPipe's landmarks on the camera",
               until=lambda s: s.startswith("face found"))
    # What reaches the browser is throttled: servo state <= 20 Hz (a mode change may add one),
    # camera <= 15 fps, counted over a window of at least 2 s.
    counts = "[performance.now(), morpheus.metrics.servoMessages, morpheus.metrics.cameraFrames]"
    t0, servo0, camera0 = js(browser, counts)
    wait_until(lambda: js(browser, "performance.now()") - t0, 10, "two seconds never passed",
               until=lambda ms: ms >= 2000, every=0.25)
    t1, servo1, camera1 = js(browser, counts)
    servo_hz, camera_fps = ((n1 - n0) / ((t1 - t0) / 1e3)
                            for n0, n1 in ((servo0, servo1), (camera0, camera1)))
    print(f"page receives servo state at {servo_hz:.1f} Hz, camera at {camera_fps:.1f} fps")
    assert 5 < servo_hz <= 20 * 1.05 + 0.5 and 3 < camera_fps <= 15 * 1.05 + 0.5, \
        (servo_hz, camera_fps)
    n_bars = js(browser, "document.querySelectorAll('#motors .bar').length")
    assert n_bars == len(SPEC.motors)
    first_servo = js(browser, "morpheus.metrics.firstServoAt")
    print(f"page load event {url_ms:.0f} ms, first servo state shown {first_servo:.0f} ms after "
          f"navigation, driver.get {deployment['page_open_s'] * 1e3:.0f} ms")
    assert url_ms < 5000, f"the page took {url_ms:.0f} ms to load"
    screenshot(browser, "idle", deployment["tmp"])


def test_speaking_a_sentence_moves_the_motor_bars(deployment, browser):
    status = speak(browser)
    assert status.startswith("sent"), status
    changes = wait_bars_moving(browser, 20)
    wait_until(lambda: js(browser, "document.getElementById('servo-info').textContent"), 10,
               "servo/state never said it plays the utterance",
               until=lambda s: "playing console-" in s)
    wait_until(lambda: js(browser, "Math.max(...[...document.querySelectorAll('#blendshapes "
                                   ".val')].map(e => Number(e.textContent)))"), 10,
               "the blendshape bars stayed at 0", until=lambda v: v > 0.05)
    print(f"{changes} bar changes while speaking")
    screenshot(browser, "speaking", deployment["tmp"])


def test_stop_freezes_the_bars_within_100_ms_of_the_click(deployment, browser):
    from selenium.webdriver.common.by import By

    ticks: deque = deque()
    sub = deployment["session"].declare_subscriber(
        KEYS.servo_state, lambda s: ticks.append((time.monotonic(), s.payload.to_bytes())))
    try:
        speak(browser)
        wait_bars_moving(browser, 10)
        # Click while they move: the last change must be recent, or a freeze proves nothing.
        wait_until(lambda: js(browser, "performance.now() - morpheus.metrics.lastBarChangeAt"), 10,
                   "the bars were not moving when STOP was to be clicked", until=lambda d: d < 60)
        browser.find_element(By.ID, "estop").click()
        # The page timestamps everything itself; polling slowly leaves its main thread alone.
        seen = wait_until(lambda: js(browser, "morpheus.metrics.estopSeenAt"), 5,
                          "the page never showed the head in estop after STOP", every=0.1)
        clicked = js(browser, "morpheus.metrics.estopClickAt")
        frozen = js(browser, "morpheus.motorValues()")
        watch_until = time.monotonic() + STILL_WINDOW_S
        # The bars are watched for a whole second: nothing may move once estop is shown.
        wait_until(lambda: time.monotonic() >= watch_until, STILL_WINDOW_S + 5,
                   "the still window did not end", every=0.1,
                   until=lambda done: done or js(browser, "morpheus.motorValues()") != frozen)
        assert js(browser, "morpheus.motorValues()") == frozen, "a bar moved after estop was shown"
        last_change = js(browser, "morpheus.metrics.lastBarChangeAt")
        freeze_ms = max(seen, last_change) - clicked
        # Where the time went, on the one clock of this machine (epoch ms).
        origin = js(browser, "performance.timeOrigin")
        sent_ns, tick_ns, console_ns = (js(browser, f"morpheus.metrics.{k}") for k in (
            "estopSentNs", "estopTickNs", "estopConsoleNs"))
        split = (f" (click to put {sent_ns / 1e6 - origin - clicked:.1f} ms, put to estop tick "
                 f"{(tick_ns - sent_ns) / 1e6:.1f} ms, tick to the console "
                 f"{(console_ns - tick_ns) / 1e6:.1f} ms, console to shown "
                 f"{origin + seen - console_ns / 1e6:.1f} ms)"
                 if sent_ns and tick_ns and console_ns else "")
        print(f"STOP: estop shown {seen - clicked:.1f} ms after the click, last bar change "
              f"{last_change - clicked:.1f} ms after it; frozen {freeze_ms:.1f} ms after the "
              f"click{split}; the page's main thread so far: "
              f"{js(browser, 'morpheus.metrics.longTasks')} long tasks, the longest "
              f"{js(browser, 'morpheus.metrics.longestTaskMs'):.0f} ms; slowest handler per "
              f"message kind (ms): {js(browser, 'morpheus.metrics.handlerMaxMs')}")
        assert freeze_ms <= FREEZE_LIMIT_MS, (
            f"the bars froze {freeze_ms:.1f} ms after the click (limit {FREEZE_LIMIT_MS} ms)"
            f"{split}")
        assert js(browser, "morpheus.mode()") == "estop"
        # On the bus too: actuation reports estop, and holds every motor where it was.
        states = [ServoState.decode(p) for _, p in list(ticks)]
        first_stop = next(i for i, st in enumerate(states) if st.mode == "estop")
        # The last 0.5 s before the STOP: the page draws what the bus said a little earlier, and
        # on a loaded machine (a fresh-clone run beside two trainings, load ~6) its bars still
        # changed while the bus's last 100 ms (5 ticks) held one pose.
        before = states[max(0, first_stop - 25):first_stop]
        assert len({st.raw.tobytes() for st in before}) > 1, \
            "the head was not moving when STOP took hold: the freeze proves nothing"
        late = [ServoState.decode(p) for t, p in list(ticks) if t >= watch_until - 0.8]
        assert late and all(st.mode == "estop" for st in late), {st.mode for st in late}
        assert all((st.raw == late[0].raw).all() for st in late), "servo/state moved in estop"
        screenshot(browser, "estop", deployment["tmp"])
    finally:
        sub.undeclare()
        browser.find_element(By.ID, "release").click()
    wait_until(lambda: js(browser, "morpheus.mode()"), 10, "release did not leave estop",
               until=lambda m: m not in ("estop", "cut"))


def test_escape_stops_the_head_and_shift_r_releases_it(deployment, browser):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys as Key

    ActionChains(browser).send_keys(Key.ESCAPE).perform()
    wait_until(lambda: js(browser, "morpheus.mode()"), 5, "Escape did not e-stop the head",
               until=lambda m: m == "estop")
    ActionChains(browser).key_down(Key.SHIFT).send_keys("R").key_up(Key.SHIFT).perform()
    wait_until(lambda: js(browser, "morpheus.mode()"), 5, "Shift+R did not release the head",
               until=lambda m: m not in ("estop", "cut"))


def test_bad_messages_on_the_bus_are_counted_and_the_page_keeps_running(deployment, browser):
    session = deployment["session"]
    for payload in (b"", b"\xc1", b"\x81\xa1v\x07", b"not msgpack at all"):
        session.put(KEYS.servo_state, payload)
        session.put(KEYS.landmarks, payload)
    rejected = "((morpheus.health() || {}).bridge || {rejected: {}}).rejected"
    wait_until(lambda: js(browser, rejected), 10,
               "the page's bridge line never counted the 4 bad servo/state payloads",
               until=lambda r: r.get("servo/state", 0) >= 4)
    before = js(browser, "morpheus.metrics.servoMessages")
    wait_until(lambda: js(browser, "morpheus.metrics.servoMessages") - before, 5,
               "servo state stopped reaching the page after bad messages", until=lambda n: n > 5)


def wait_stable(probe, timeout: float, what: str, apart: float):
    """The value of `probe()` once two calls `apart` seconds apart agree."""
    last = [probe()]

    def settled():
        value, previous = probe(), last[0]
        last[0] = value
        return value == previous

    wait_until(settled, timeout, what, every=apart, show=lambda _: repr(last[0]))
    return last[0]


def replay_view(driver) -> dict:
    return js(driver, "morpheus.state.replay") or {}


def test_a_recording_started_and_stopped_on_the_page_replays_with_pause_and_step(deployment,
                                                                                  browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    click = lambda element_id: browser.find_element(By.ID, element_id).click()  # noqa: E731
    click("record")
    wait_until(lambda: health_state(browser, "recorder"), 30,
               "the recorder started from the page never came alive", until=lambda s: s == "alive")
    received = lambda: js(browser, "(morpheus.health().services.recorder.counters || {})"  # noqa
                                   ".received || 0")
    wait_until(received, 20, "the recorder wrote fewer than 100 messages", until=lambda n: n >= 100)
    click("record")
    # Found and clicked in one script: the list is re-rendered every few seconds, so an element
    # found by one call may be gone by the next.
    wait_until(lambda: js(browser, "(b => b ? (b.click(), b.dataset.replay) : null)("
                                   "document.querySelector('#recordings button[data-replay]'))"),
               20, "the stopped recording is not listed with a replay button")
    wait_until(lambda: replay_view(browser), 10, "the replay did not start",
               until=lambda r: r.get("playing"))
    assert js(browser, "document.getElementById('view').textContent").startswith(
        "watching replay"), "the page does not say it shows a replay"
    if not replay_view(browser).get("can_pause"):
        pytest.skip("this install's replay() has no ReplayControl: pause/step not available")
    click("replay-pause")
    wait_until(lambda: replay_view(browser), 10, "pause did not pause the replay",
               until=lambda r: (r.get("position") or {}).get("paused"))
    # The position is reported twice a second: two reports a report period apart agree once the
    # messages already in flight at the pause are out.
    before = wait_stable(lambda: replay_view(browser)["position"]["published"], 10,
                         "the paused replay kept publishing", apart=0.6)
    click("replay-step")
    wait_until(lambda: replay_view(browser)["position"]["published"], 10,
               "step did not publish exactly one more message",
               until=lambda n: n == before + 1)
    Select(browser.find_element(By.ID, "replay-speed")).select_by_visible_text("2")
    wait_until(lambda: replay_view(browser), 10, "the speed menu did not change the replay's speed",
               until=lambda r: (r.get("position") or {}).get("speed") == 2.0)
    click("replay-stop")
    wait_until(lambda: replay_view(browser), 10, "stop did not end the replay",
               until=lambda r: not r.get("playing"))
    wait_until(lambda: js(browser, "document.getElementById('view').textContent"), 10,
               "the page did not go back to the live head", until=lambda t: t == "")


def test_a_killed_service_shows_as_dead(deployment, browser):
    vision = deployment["procs"]["vision"].proc
    assert health_state(browser, "vision") == "alive"
    vision.send_signal(signal.SIGKILL)
    vision.wait(timeout=10)
    wait_until(lambda: health_state(browser, "vision"), 15,
               "the page did not show vision as dead after it was killed",
               until=lambda s: s == "dead")
    row = browser.execute_script(
        "return document.querySelector('#health tr[data-service=vision] td:nth-child(2)')"
        ".textContent")
    assert row.startswith("dead"), row
    assert health_state(browser, "actuation") == "alive"
