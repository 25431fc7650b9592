"""Settings of the inverse service and of its training commands (self-model, inverse network)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shared.checkpoints import model_path
from shared.device import check_device_name
from shared.robot_spec import RobotSpec

SOLVERS = ("amortized", "refined", "optimize")
# auto: the head's gamut when models/<robot id>/gamut.json exists, else the literal virtual ask;
# gamut: the gamut or a clear error; literal: the virtual millimetres, never the gamut.
RETARGETS = ("auto", "gamut", "literal")


@dataclass(frozen=True)
class SolverConfig:
    """Per-frame gradient descent through the frozen self-model (the paper's method)."""
    steps: int = 40  # Adam steps per frame from a warm start; 40 converge on held-out targets
    lr: float = 0.05  # step size in normalized command units; commands live in [0, 1]
    smooth: float = 0.05  # weight of ||u - u_prev||^2 (mm-scale loss): damps frame-to-frame jitter
    refine_steps: int = 5  # steps of the same descent after the amortized guess (solver "refined")

    def __post_init__(self):
        if self.steps < 1 or self.refine_steps < 0:
            raise ValueError("solver steps must be >= 1 and refine_steps >= 0; set e.g. "
                             "--set steps=40 --set refine_steps=5")
        if not (0 < self.lr <= 1.0) or self.smooth < 0:
            raise ValueError(f"solver lr must be in (0, 1] and smooth >= 0 (got lr={self.lr}, "
                             f"smooth={self.smooth})")


@dataclass(frozen=True)
class InverseConfig:
    """The inverse service: blendshape frames in, motor frames out, on the same timeline."""
    # Frozen self-model (morpheus train selfmodel) and amortized network (morpheus train inverse);
    # None: the robot's own, models/<robot id>/selfmodel.pt and inverse.pt (`selfmodel_path`).
    selfmodel: Path | None = None
    inverse: Path | None = None
    solver: str = "amortized"  # amortized (fast), refined (+ a few descent steps), optimize
    # Streamed (live) frames have no time to spare: the amortized network, whatever `solver` is.
    live_solver: str = "amortized"
    steps: int = 40  # descent steps per frame for solver=optimize
    lr: float = 0.05  # descent step size
    smooth: float = 0.05  # temporal smoothness weight for the descent
    refine_steps: int = 5  # descent steps after the amortized guess for solver=refined
    gain: float = 1.0  # scales the retargeted displacement (a head with little travel: < 1)
    threads: int = 1  # torch threads: one frame is small, more threads only add overhead
    # Where the models solve: cpu (one amortized frame is 0.05 ms here, which a GPU kernel launch
    # is unlikely to beat), auto (CUDA when torch sees one) or cuda[:N].
    device: str = "cpu"
    retarget: str = "auto"  # see RETARGETS: the robot's own version of the ask (its gamut) or not
    gamut: Path | None = None  # None: models/<robot id>/gamut.json (`morpheus train gamut`)

    def __post_init__(self):
        if self.retarget not in RETARGETS:
            raise ValueError(f"retarget {self.retarget!r} is not one of {RETARGETS}; set "
                             f"--set retarget=auto")
        for name in ("solver", "live_solver"):
            if getattr(self, name) not in SOLVERS:
                raise ValueError(f"{name} {getattr(self, name)!r} is not one of {SOLVERS}; set "
                                 f"--set {name}=amortized")
        if not 0 < self.gain <= 3:
            raise ValueError(f"gain {self.gain} is outside (0, 3]; 1 keeps the virtual amplitude")
        if self.threads < 1:
            raise ValueError("threads must be >= 1")
        check_device_name(self.device)
        self.solver_config()  # validates steps/lr/smooth with its own messages

    def solver_config(self) -> SolverConfig:
        return SolverConfig(self.steps, self.lr, self.smooth, self.refine_steps)

    def selfmodel_path(self, spec: RobotSpec) -> Path:
        return self.selfmodel or model_path(spec.robot_id, "selfmodel")

    def inverse_path(self, spec: RobotSpec) -> Path:
        return self.inverse or model_path(spec.robot_id, "inverse")


@dataclass(frozen=True)
class SelfModelTrainConfig:
    """`morpheus train selfmodel`: an L1-trained MLP per face group from a babbling dataset."""
    hidden: int = 256  # MLP width; 256 x 3 layers fits 5,000 samples without underfitting
    layers: int = 3  # hidden layers per group network
    epochs: int = 120  # full passes; on the 5,000 twin samples validation error is best at ~40-80
    batch: int = 256  # mini-batch size
    lr: float = 2e-3  # Adam; the paper's 1e-5 needs far more epochs for the same error
    weight_decay: float = 1e-4  # against fitting detector noise (0.53 mm neutral spread here)
    holdout: float = 0.1  # fraction of samples held out for the reported error
    val_fraction: float = 0.1  # of the rest, for choosing the epoch kept (never the held-out)
    seed: int = 0  # split and initialisation
    threads: int = 1  # torch threads; measured here: 10 ms/step on 1, 275 ms on 2 (shared cores)
    # Ridge weight of the groups' cubic least-squares fits (the input choice and the start);
    # None: chosen per group on held-out rows (selfmodel.RIDGE_CHOICES), which matters below
    # ~2,000 samples. The shipped pair pins 0.1 (selfmodel.RIDGE), the weight it was made with.
    ridge: float | None = None
    # Centres of each group's kernel path over the cubic's residual (selfmodel.KernelPath; at
    # most the training rows); 0: none, the checkpoints before it. 1,500 measured on 5,000 random
    # poses: held-out 0.428 (cubic ridge alone) -> 0.341 mm; all 5,000 centres 0.328, 800 0.352.
    kernel_centres: int = 1500

    def __post_init__(self):
        if self.kernel_centres < 0:
            raise ValueError(f"kernel_centres must be >= 0 (0: no kernel path), got "
                             f"{self.kernel_centres}")
        if self.ridge is not None and not self.ridge > 0:
            raise ValueError(f"ridge must be positive, or unset to choose it (got {self.ridge})")
        if self.hidden < 8 or self.layers < 1 or self.epochs < 1 or self.batch < 1:
            raise ValueError("hidden >= 8, layers >= 1, epochs >= 1 and batch >= 1 are needed")
        if not (0 < self.holdout < 0.5 and 0 < self.val_fraction < 0.5):
            raise ValueError(f"holdout {self.holdout} and val_fraction {self.val_fraction} must "
                             f"be in (0, 0.5), e.g. 0.1")
        if not self.lr > 0:
            raise ValueError("lr must be positive")


@dataclass(frozen=True)
class InverseTrainConfig:
    """`morpheus train inverse`: blendshapes -> commands, trained through the frozen self-model."""
    hidden: int = 256  # width of the amortized network
    layers: int = 2  # hidden layers; a shallow net keeps one frame well under 1 ms
    steps: int = 8000  # optimisation steps (4000 before imagined babbling: see imagined_poses)
    batch: int = 256  # sampled coefficient vectors per step
    lr: float = 2e-3  # Adam
    active: float = 0.25  # probability that a blendshape is active in a sampled vector
    smooth_prior: float = 0.0  # L2 pull towards the neutral pose (0: off)
    # Imagined babbling: this many poses of a fresh babbling plan, their landmarks predicted by
    # the frozen self-model, added to the reachable rows (with `reachable_share`). The network
    # fits its own training rows no better than held-out ones (0.365 / 0.367 mm through the
    # self-model), so it lacks examples, not capacity (512 x 3 did worse). Held-out reachable
    # poses through the self-model: 0.365 mm without, 0.295 with 20,000 (4000 steps), 0.268 with
    # 60,000 and 8000 steps; blendshape asks 0.828 / 0.832 / 0.821 (models/morpheus/README.md).
    imagined_poses: int = 60_000
    imagined_share: float = 0.2  # of each batch, beside the real reachable rows' share
    gain: float = 1.0  # retargeting gain used while training (keep equal to the service's)
    seed: int = 0
    threads: int = 1  # see SelfModelTrainConfig.threads

    def __post_init__(self):
        if self.hidden < 8 or self.layers < 1 or self.steps < 1 or self.batch < 1:
            raise ValueError("hidden >= 8, layers >= 1, steps >= 1 and batch >= 1 are needed")
        if not 0 < self.active <= 1:
            raise ValueError(f"active {self.active} must be in (0, 1]")
        if self.imagined_poses < 0 or not 0 <= self.imagined_share < 1:
            raise ValueError(f"imagined_poses {self.imagined_poses} must be >= 0 (0: off) and "
                             f"imagined_share {self.imagined_share} in [0, 1)")
