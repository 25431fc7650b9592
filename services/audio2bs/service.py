"""The audio2bs service: speech/utterance and speech/pcm in, face/blendshapes out.

One audio2bs serves a fleet (config `robots = "all"`, the default): it subscribes to
morpheus/*/speech/** and publishes each utterance's frames under the robot id of the key it came
on, so every head (its own inverse and actuation) gets only its own speech's frames. Its liveliness
token and status are morpheus/*/alive/audio2bs and morpheus/*/status/audio2bs, which a query for any
one robot's finds.

An utterance is decoded whole and its frames published at once on the utterance timeline
(frame k due at t0 + k/30 s; actuation queues them). A stream (PcmChunk with a stream id) is decoded
chunk by chunk with bounded look-ahead and its frames published as they become final, marked live.
The model is passed in (`Audio2BS`), loaded and warmed up before the service declares itself alive.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from services.audio2bs.config import Audio2BSConfig
from services.audio2bs.features import AudioError
from services.audio2bs.runtime import Audio2BS, Stream
from shared.blendshapes import NUM_BLENDSHAPES
from shared.keys import ANY_ROBOT, Keys, split_key
from shared.messages import BlendshapeFrame, PcmChunk, Utterance
from shared.service import Publisher, SampleMeta, Service
from shared.speech import SAMPLE_RATE
from shared.wire import now_ns

log = logging.getLogger("morpheus.audio2bs")


@dataclass
class _StreamState:
    stream: Stream
    out: Publisher  # face/blendshapes of the robot the stream came from
    next_seq: int
    t0_ns: int
    last_seen: float
    sent: int = 0
    # The worker (chunks) and the reaper (quiet streams) both drive a stream: one at a time.
    lock: threading.Lock = field(default_factory=threading.Lock)
    closed: bool = False


class Audio2BSService(Service):
    name = "audio2bs"

    def __init__(self, *, model: Audio2BS, config: Audio2BSConfig, **kw):
        super().__init__(config=config, **kw)
        self.model = model
        # (robot, stream id) -> state: two heads may use the same stream id.
        self.streams: dict[tuple[str, str], _StreamState] = {}
        self._streams_lock = threading.Lock()
        self._outs: dict[str, Publisher] = {}  # robot id -> its face/blendshapes publisher
        self._outs_lock = threading.Lock()

    def setup(self) -> None:
        # Publishers are declared per robot as its first speech arrives (see `_out`).
        self.subscribe(self.keys.utterance, Utterance, self.on_utterance, queue_size=16)
        self.subscribe(self.keys.pcm, PcmChunk, self.on_pcm, queue_size=1024)

    def extra_status(self) -> dict:
        with self._streams_lock:
            open_streams = len(self.streams)
        with self._outs_lock:
            robots = sorted(self._outs)
        return {"open_streams": open_streams, "robots": robots}

    def _out(self, meta: SampleMeta) -> Publisher | None:
        """The face/blendshapes publisher of the robot whose key `meta` came on (None, counted
        and logged, past `max_robots`)."""
        robot = split_key(meta.key)[0]
        with self._outs_lock:
            out = self._outs.get(robot)
            if out is None:
                if len(self._outs) >= self.config.max_robots:
                    self.counters.inc("too_many_robots", meta.key)
                    self._badlog.warn("robots", f"audio2bs: speech for a robot past max_robots="
                                      f"{self.config.max_robots} ({robot!r}) is ignored; raise "
                                      f"--set max_robots=N if the fleet is that big")
                    return None
                out = self._outs[robot] = self.publisher(Keys(robot).blendshapes,
                                                         BlendshapeFrame)
            return out

    # -- utterances ------------------------------------------------------------------------
    def on_utterance(self, msg: Utterance, meta: SampleMeta) -> None:
        out = self._out(meta)
        if out is None:
            return
        t = time.monotonic()
        try:
            # the speaker is the person this robot listens to: its baseline is per robot
            r = self.model.utterance(msg.pcm, msg.sample_rate, emotion=msg.emotion,
                                     intensity=msg.intensity, style=msg.style,
                                     speaker=split_key(meta.key)[0])
        except AudioError as e:
            self.counters.inc("bad_audio", meta.key)
            log.warning("utterance %s: %s", msg.utterance_id, e)
            return
        for w in r.warnings:
            log.warning("utterance %s: %s", msg.utterance_id, w)
        t0 = msg.t0_ns or now_ns() + int(self.config.start_delay_s * 1e9)
        n = len(r.frames)
        for k, coeffs in enumerate(r.frames):
            out.put(BlendshapeFrame(msg.utterance_id, k, coeffs.astype(np.float32), t0_ns=t0,
                                    emotion=r.emotion, final=k == n - 1))
        log.info("utterance %s (%s): %d frames (%s) in %.0f ms", msg.utterance_id, out.key, n,
                 r.emotion, 1000 * (time.monotonic() - t))

    # -- streams ---------------------------------------------------------------------------
    def on_pcm(self, msg: PcmChunk, meta: SampleMeta) -> None:
        sid = (split_key(meta.key)[0], msg.stream_id)
        with self._streams_lock:
            st = self.streams.get(sid)
        if st is None:
            out = self._out(meta)
            if out is None:
                return
            if msg.seq != 0:
                log.warning("stream %s: first chunk seen has seq %d; starting from it",
                            msg.stream_id, msg.seq)
            st = _StreamState(self.model.stream(msg.emotion, msg.intensity, msg.style,
                                                msg.sample_rate, speaker=sid[0]),
                              out, msg.seq, msg.t0_ns or now_ns(), time.monotonic())
            with self._streams_lock:
                self.streams[sid] = st
        if msg.seq != st.next_seq:
            self.counters.inc("pcm_gaps", meta.key)
            log.warning("stream %s: expected chunk %d, got %d (lost or reordered); continuing",
                        msg.stream_id, st.next_seq, msg.seq)
        st.next_seq = msg.seq + 1
        st.last_seen = time.monotonic()
        with st.lock:
            if st.closed:  # the reaper closed it just now: this chunk starts nothing
                return
            try:
                frames = (st.stream.push(msg.pcm) if len(msg.pcm)
                          else np.zeros((0, NUM_BLENDSHAPES), np.float32))
                tail = st.stream.finish() if msg.final else None
            except AudioError as e:
                self.counters.inc("bad_audio", meta.key)
                log.warning("stream %s: %s; closing it", msg.stream_id, e)
                tail = st.stream.finish()
                frames = np.zeros((0, NUM_BLENDSHAPES), np.float32)
            self._publish(sid, st, frames, tail)

    def _publish(self, sid: tuple[str, str], st: _StreamState, frames: np.ndarray,
                 tail) -> None:
        rows = frames if tail is None else np.concatenate([frames, tail])
        final = tail is not None
        emotion = st.stream.recognised
        for i, coeffs in enumerate(rows):
            st.out.put(BlendshapeFrame(sid[1], st.sent, coeffs.astype(np.float32),
                                       t0_ns=st.t0_ns, emotion=emotion, live=True,
                                       final=final and i == len(rows) - 1))
            st.sent += 1
        if final:
            st.closed = True
            with self._streams_lock:
                self.streams.pop(sid, None)
            log.info("stream %s (%s): ended after %d frames", sid[1], st.out.key, st.sent)

    def loop(self) -> None:
        """Close streams that went quiet (their sender died without a final chunk)."""
        while not self.stop_event.wait(0.5):
            now = time.monotonic()
            with self._streams_lock:
                stale = [(k, s) for k, s in self.streams.items()
                         if now - s.last_seen > self.config.stream_timeout_s]
            for sid, st in stale:
                with st.lock:
                    if st.closed:
                        continue
                    log.warning("stream %s (%s): no chunk for %.1f s; closing it", sid[1],
                                st.out.key, self.config.stream_timeout_s)
                    self._publish(sid, st, np.zeros((0, NUM_BLENDSHAPES), np.float32),
                                  st.stream.finish())


def build_service(spec, zenoh, cfg: Audio2BSConfig) -> Audio2BSService:
    """Load and warm up the model, then make the service (used by the CLI and __main__)."""
    model = Audio2BS.load(cfg.checkpoint, max_seconds=cfg.max_seconds,
                          block_frames=cfg.block_frames, threads=cfg.threads, device=cfg.device)
    warm = (np.sin(np.arange(SAMPLE_RATE) * 0.05) * 3000).astype(np.int16)  # librosa/numba JIT
    model.utterance(warm, SAMPLE_RATE)
    s = model.stream()
    s.push(warm)
    s.finish()
    robot_id = ANY_ROBOT if cfg.robots == "all" else spec.robot_id
    return Audio2BSService(robot_id=robot_id, zenoh=zenoh, config=cfg, model=model)
