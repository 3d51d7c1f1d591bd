"""OpenCV's trackers as peers, run in their own venv so the package keeps opencv-python-headless.

``run_peers(frames_spec, init_xywh, ...)`` creates ``.venv-peers`` (once) with
opencv-contrib-python-headless and numpy, then runs :mod:`bench._peer_worker` there on the
same frames our tracker sees. Each peer is initialised with the ground-truth box, as the paper
initialised its hand-started trackers.
"""

from __future__ import annotations

import json
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np

__all__ = ["PEERS", "PeerError", "peer_python", "run_peers"]

PEERS = ("MeanShift", "MIL", "Boosting", "TLD", "MedianFlow", "KCF", "CSRT", "MOSSE")
_ROOT = Path(__file__).resolve().parent.parent
_VENV = _ROOT / ".venv-peers"


class PeerError(RuntimeError):
    """The peer venv could not be made or the worker failed; the message says which."""


def peer_python(venv_dir: Path = _VENV) -> Path:
    """The peer venv's interpreter, creating the venv and installing contrib on first use."""
    py = venv_dir / "bin" / "python"
    stamp = venv_dir / ".installed"
    if not stamp.exists():
        print(f"bench.peers: creating {venv_dir} with opencv-contrib-python-headless (once)", file=sys.stderr)
        venv.EnvBuilder(with_pip=True, clear=True).create(venv_dir)
        r = subprocess.run(
            [str(py), "-m", "pip", "install", "--quiet", "opencv-contrib-python-headless", "numpy"],
            capture_output=True, text=True,
        )
        if r.returncode != 0:
            raise PeerError(f"cannot install opencv-contrib-python-headless into {venv_dir}: {r.stderr.strip()[-400:]}")
        stamp.touch()
    return py


def run_peers(
    frames_spec: dict,
    init_xywh: np.ndarray,
    init_frame: int = 0,
    trackers: tuple[str, ...] = PEERS,
    timeout_s: float = 3600.0,
) -> dict[str, dict]:
    """Boxes per frame (``(n, 4)`` array, NaN rows where lost) and fps for each peer."""
    job = {"frames": frames_spec, "init_xywh": [float(v) for v in init_xywh], "init_frame": int(init_frame), "trackers": list(trackers)}
    r = subprocess.run(
        [str(peer_python()), str(_ROOT / "bench" / "_peer_worker.py")],
        input=json.dumps(job), capture_output=True, text=True, timeout=timeout_s,
    )
    if r.returncode != 0:
        raise PeerError(f"peer worker failed: {r.stderr.strip()[-600:]}")
    out = {}
    for name, res in json.loads(r.stdout).items():
        boxes = np.array([b if b is not None else [np.nan] * 4 for b in res["boxes"]], dtype=float).reshape(-1, 4)
        out[name] = {"boxes": boxes, "fps": res["fps"], "error": res["error"]}
    return out
