"""Where the loop loses what it was asked: the self-model's view of the same utterances.

`morpheus eval loop` measures what the camera saw (`closed_fraction`). That number mixes three
losses, and each calls for a different fix. Through the frozen self-model of the head, on the
same frames and the same asked displacements:

- `ceiling`: the best the self-model knows how to do, by long descent from the commands that were
  sent (`CEILING_STEPS` projected Adam steps, no smoothing): what any solver could reach if the
  self-model were right. 1 - ceiling is the ask the head cannot make as far as its own model
  knows (the rig's expression outside the motors' reach, or the rig and the head disagreeing on
  what a motion looks like);
- `believed`: what the self-model says the commands actually sent achieve. ceiling - believed is
  the solver's share (and the retargeting's: the service solves a gated ask, this scores the
  literal one);
- the seen `closed_fraction` (loop_eval). believed - seen is the self-model being wrong on these
  poses, plus servo travel and timing the lag compensation did not take out.

These are the self-model's beliefs, reported beside the measurement, never instead of it.
"""
from __future__ import annotations

import numpy as np

from shared.face_regions import REPORT_REGIONS, region_errors_mm

# Steps from the sent commands. Measured with the shipped self-model on 1,500 noisy reachable
# frames started from rest: mean error 0.3720 / 0.3711 / 0.3708 / 0.3707 mm after 100 / 200 /
# 300 / 400 steps (~50 s for 300 on the loaded 2-core machine).
CEILING_STEPS = 300
CEILING_LR = 0.02


def motor_matrix(motor_frames, motor_ids: tuple[int, ...], start: np.ndarray,
                 n_frames: int) -> np.ndarray:
    """(n_frames, M) commands in the self-model's motor order, by blendshape frame index. A frame
    that never arrived repeats its predecessor; a motor a frame leaves out keeps its last value
    (the start pose until it is first sent)."""
    col = {int(m): j for j, m in enumerate(motor_ids)}
    by_frame: dict[int, list] = {}
    for f in motor_frames:
        by_frame.setdefault(int(f.frame_index), []).append(f)
    out = np.empty((n_frames, len(motor_ids)), np.float32)
    last = np.asarray(start, np.float32).copy()
    for k in range(n_frames):
        for f in by_frame.get(k, ()):
            for m, v in zip(f.motor_ids, f.targets):
                j = col.get(int(m))
                if j is not None:
                    last[j] = float(v)
        out[k] = last
    return out


def predicted_disp(selfmodel, commands: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(T, 468, 2) mm: what the self-model says `commands` show, relative to the rest commands."""
    import torch

    with torch.no_grad():
        u = torch.as_tensor(np.clip(commands, 0, 1), dtype=torch.float32)
        r = torch.as_tensor(rest[None], dtype=torch.float32)
        return (selfmodel(u) - selfmodel(r)).numpy()


def ceiling_commands(selfmodel, target_disp: np.ndarray, init: np.ndarray, rest: np.ndarray,
                     steps: int = CEILING_STEPS, lr: float = CEILING_LR) -> np.ndarray:
    """Commands in [0, 1] that bring the self-model's displacement (from the rest commands) as near
    the target as projected Adam finds from `init`: the loss is the frame's mean L2 per landmark,
    the loop's own measure. Each frame on its own (no smoothing): an upper bound, not a motion."""
    import torch

    from services.inverse.solvers import freeze

    model = freeze(selfmodel)
    target = torch.as_tensor(target_disp, dtype=torch.float32)
    with torch.no_grad():
        base = model(torch.as_tensor(rest[None], dtype=torch.float32))
    u = torch.as_tensor(np.clip(init, 0, 1), dtype=torch.float32).clone().requires_grad_(True)
    opt = torch.optim.Adam([u], lr=lr)
    for _ in range(steps):
        err = torch.linalg.vector_norm(model(u) - base - target, dim=-1).mean(dim=-1).sum()
        opt.zero_grad(set_to_none=True)
        err.backward()
        opt.step()
        with torch.no_grad():
            u.clamp_(0.0, 1.0)
    return u.detach().numpy()


class RegionTally:
    """Asked motion and error per report region (and 'all'), weighted by frames over utterances."""

    def __init__(self):
        self.asked = {r: 0.0 for r in (*REPORT_REGIONS, "all")}
        self.error = dict(self.asked)
        self.frames = 0

    def add(self, achieved: np.ndarray, target: np.ndarray, rest: np.ndarray) -> tuple[dict, dict]:
        """One utterance's (T, 468, 2) achieved and target landmarks against `rest` (the same
        frame of reference); returns its own asked and error per region."""
        asked = region_errors_mm(target, np.broadcast_to(rest, target.shape))
        err = region_errors_mm(achieved, target)
        n = len(target)
        for r in self.asked:
            self.asked[r] += asked[r] * n
            self.error[r] += err[r] * n
        self.frames += n
        return asked, err

    def means(self) -> tuple[dict, dict]:
        return ({r: v / self.frames for r, v in self.asked.items()},
                {r: v / self.frames for r, v in self.error.items()})


def budget(selfmodel, utterances: list[tuple[np.ndarray, np.ndarray]],
           rest: np.ndarray) -> dict[str, RegionTally]:
    """`utterances`: (target_disp (T, 468, 2) mm from the head's rest, commands sent (T, M)).
    Returns {"believed": tally, "ceiling": tally} of the self-model's displacement for the sent
    commands and for the ceiling's against the targets."""
    out = {}
    for name in ("believed", "ceiling"):
        tally = RegionTally()
        for target, sent in utterances:
            if len(target):
                u = sent if name == "believed" else ceiling_commands(selfmodel, target, sent, rest)
                tally.add(predicted_disp(selfmodel, u, rest), target, np.zeros_like(target[0]))
        out[name] = tally
    return out
