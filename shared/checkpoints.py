"""Loading our own torch checkpoints safely and with errors that say how to remake them.

Checkpoints are loaded with `weights_only=True`: a checkpoint is data (tensors, numbers, strings,
lists, dicts), never code, so a file from elsewhere cannot run anything when it is loaded. Every
checkpoint is a dict with a `kind` and a `version`, checked here."""
from __future__ import annotations

import pickle
import re
from pathlib import Path


def load_checkpoint(path: str | Path, kind: str, version: int, remedy: str,
                    error: type[Exception] = ValueError) -> dict:
    """The checkpoint dict at `path`; `remedy` is the command that makes one."""
    import torch

    path = Path(path)
    if not path.exists():
        raise error(f"no checkpoint at {path}; make one with `{remedy}`")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as e:
        code = re.search(r"Unsupported global: GLOBAL [\w.]+", str(e))
        reason = (f"it holds code, not only data: {code.group(0)}" if code
                  else str(e).strip().splitlines()[0][:200])
        raise error(f"{path} is not a readable checkpoint ({reason}); remake it with "
                    f"`{remedy}`") from e
    if not isinstance(ck, dict) or ck.get("kind") != kind:
        raise error(f"{path} is not a {kind} checkpoint; remake it with `{remedy}`")
    if ck.get("version") != version:
        raise error(f"{path} has checkpoint version {ck.get('version')}, this build reads "
                    f"{version}; remake it with `{remedy}`")
    return ck
