"""smc-servo from Python: the paper's visual servoing loop (render → track → control → arm).

Oliveira, Peixoto, Leite and Hsu's unit vector sliding mode controller with a monitoring
function drives a planar arm from a camera whose rotation ψ is unknown. Everything here calls
the Rust library that the ``smc-servo`` command line uses: the same validation, the same
messages (``ValueError`` naming the key) and the same results.

>>> import smc_servo
>>> r = smc_servo.run(smc_servo.Scenario.builtin("paper"), measurement="ideal")
>>> r.switch_sequence
[0, 1, 2, 3, 0]

- :class:`Scenario`: built-ins, TOML text or files, ``set(key, value)``, ``to_toml()``;
- :func:`run`: one closed-loop run → :class:`Run` (log as numpy arrays, summary, switches);
- :func:`sweep`: a sweep plan → its results table;
- :class:`Renderer` and :func:`track`: camera frames as numpy arrays, and the tracker on them;
- your own rig (:mod:`smc_servo.rig`): :class:`Servo` (the controller with its lost-target
  policy, stepped by you), :class:`Tracker` (the window tracker, frame by frame), :class:`Arm`
  (the Cartesian → joint map) and :class:`ExternalLoop` (the project's loop around your camera
  and arm, with its log, summary and figures);
- ``smc_servo/VisualServo-v0``: a Gymnasium environment (registered when gymnasium is
  installed; see :mod:`smc_servo.env`), and :class:`smc_servo.policies.SmcMonitor`, the paper's
  controller as its policy.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import importlib.util as _util
import os
import sys
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

# Mesa's CPU drivers (lavapipe, llvmpipe) hand each draw to a thread pool; for the window-sized
# work of runs and the environment the hand-offs cost more than they save (the command line
# sets the same for `run` and rendered sweeps). A value set before the import wins. Mesa reads
# it when a GPU is opened, so a GPU opened inside `_mesa_pool()` gets the pool back.
_LP_OURS = "LP_NUM_THREADS" not in os.environ
os.environ.setdefault("LP_NUM_THREADS", "0")


@contextlib.contextmanager
def _mesa_pool():
    """Mesa's own thread pool for a GPU opened inside: what the vector environment's batch of
    windows wants (its one render of every sub-env's window is most of a step, and on 2 cores
    the pool's two rasterisers take about a fifth off a 64-window step). Unless the user set
    ``LP_NUM_THREADS``, which always wins."""
    ours = _LP_OURS and os.environ.get("LP_NUM_THREADS") == "0"
    if ours:
        del os.environ["LP_NUM_THREADS"]
    try:
        yield
    finally:
        if ours:
            os.environ["LP_NUM_THREADS"] = "0"

from . import _native  # noqa: E402

__version__ = _native.__version__

__all__ = [
    "Scenario",
    "Run",
    "run",
    "sweep",
    "Renderer",
    "track",
    "Sweep",
    "toml_value",
    "Servo",
    "ServoStep",
    "Tracker",
    "Track",
    "Arm",
    "JointCommand",
    "Reading",
    "ExternalLoop",
    "CameraInfo",
]

PathLike = Union[str, "os.PathLike[str]"]


def toml_value(v: Any) -> str:
    """A Python value as TOML (what ``--set KEY=VALUE`` takes): bool, int, float (nan and inf
    included, which validation then names), str, lists and dicts of these."""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        f = float(v)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


class Scenario:
    """A validated scenario. Every change is validated at once: a bad key or value raises
    ``ValueError`` with the command line's one-line message."""

    __slots__ = ("_inner",)

    def __init__(self, native: "_native.Scenario"):
        self._inner = native

    @staticmethod
    def builtin(name: str) -> "Scenario":
        """The built-in scenario ``name`` (see :meth:`builtins`)."""
        return Scenario(_native.Scenario.builtin(name))

    @staticmethod
    def builtins() -> Dict[str, str]:
        """Built-in scenario names and their descriptions."""
        return dict(_native.Scenario.builtins())

    @staticmethod
    def from_toml(text_or_path: PathLike) -> "Scenario":
        """A scenario from TOML text or a ``.toml`` file."""
        return Scenario(_native.Scenario.from_toml(os.fspath(text_or_path)))

    def set(self, key: str, value: Any) -> "Scenario":
        """Set a dotted key (``"camera.psi.initial"``, ``"controller.kind"``, ``"faults.0.t1"``)
        to a value, validated; returns the scenario, so calls chain."""
        self._inner = self._inner.with_overrides([f"{key}={toml_value(value)}"])
        return self

    def with_episode(self, **settings: Any) -> "Scenario":
        """A new scenario with one episode's settings, set on the typed scenario and validated
        once (what the environments draw per episode; faster than chained :meth:`set` calls):
        ``seed``, ``duration``, ``psi`` (fixed, the ψ events dropped), ``radius`` and ``phase``
        (of a circle reference), ``theta0`` (a pair), ``tracker`` ("cpu", "gpu", "auto")."""
        return Scenario(self._inner.with_episode(**settings))

    def copy(self) -> "Scenario":
        """An independent copy."""
        return Scenario(self._inner.with_overrides([]))

    def to_toml(self) -> str:
        """The complete TOML of the scenario (what ``smc-servo scenario show`` prints)."""
        return self._inner.to_toml()

    @property
    def name(self) -> str:
        """The scenario's name."""
        return self._inner.name

    @property
    def duration(self) -> float:
        """Simulated duration, s."""
        return self._inner.duration

    @property
    def seed(self) -> int:
        """The noise seed."""
        return self._inner.seed

    @property
    def fps(self) -> float:
        """Camera frames (control samples) per second."""
        return self._inner.fps

    @property
    def frame_size(self) -> Tuple[int, int]:
        """The camera frame's (width, height), px."""
        return self._inner.frame_size

    @property
    def max_speed(self) -> float:
        """The largest Cartesian speed the arm reaches, mm/s (joint-speed limit × reach)."""
        return self._inner.max_speed

    @property
    def frames(self) -> int:
        """Samples per run: t = 0, T, … ≤ duration."""
        return self._inner.frames

    @property
    def latency(self) -> float:
        """The command latency L, s: the command computed from a sample acts L later."""
        return self._inner.latency

    @property
    def dim(self) -> int:
        """The output (and command) dimension l (2 for the visual servo)."""
        return self._inner.dim

    @property
    def arm(self) -> "Arm":
        """The arm's kinematics (``[arm]``: l1, l2, the joint-speed limit, the DLS threshold)."""
        return Arm._wrap(_native.Arm.for_scenario(self._inner))

    @property
    def theta0(self) -> Tuple[float, float]:
        """θ(0), rad."""
        return self._inner.theta0

    @property
    def disc_radius(self) -> float:
        """The red disc's radius on the wrist, mm (``arm.disc_radius``)."""
        return self._inner.disc_radius

    @property
    def camera(self) -> "CameraInfo":
        """The camera of (21) as a rig needs it: intrinsics, where it looks, ψ(0)."""
        return CameraInfo(**self._inner.camera)

    def __reduce__(self):
        # A scenario pickles as its complete TOML, validated again when unpickled (so subprocess
        # vector environments can take one).
        return (_unpickle_scenario, (self.to_toml(),))

    def __repr__(self) -> str:
        return repr(self._inner)


class CameraInfo(NamedTuple):
    """A scenario's camera (``Scenario.camera``): K_p = f₀/(f₀+z₀) diag(α) R(ψ), y₀ = c − K_p x_c."""

    model: str
    """``"affine"`` (the paper's) or ``"pinhole"``."""
    mirror: bool
    """The image is mirrored (det K_p < 0: ``camera.mirror``)."""
    width: int
    """Frame width, px."""
    height: int
    """Frame height, px."""
    f0: float
    """Focal length f₀, mm."""
    z0: float
    """Depth z₀, mm."""
    alpha: Tuple[float, float]
    """Scale factors (α₁, α₂), px/mm."""
    focal_px: Tuple[float, float]
    """Focal lengths (f₀α₁, f₀α₂), px: a pinhole camera at ``distance_mm`` with these sees K_p."""
    centre: Tuple[float, float]
    """The principal point c, px (pixel i's centre at i + ½)."""
    distance_mm: float
    """The optical centre's height above the workspace plane, f₀ + z₀, mm."""
    axis_world: Tuple[float, float]
    """The workspace point x_c on the optical axis, mm (derived from ``initial_image``)."""
    psi0: float
    """ψ(0), rad."""
    tilt: Tuple[float, float]
    """Pinhole: the optical axis's tilt, rad."""
    distortion: Tuple[float, float, float, float, float]
    """Pinhole: Brown–Conrady (k1, k2, p1, p2, k3)."""


def _unpickle_scenario(text: str) -> Scenario:
    return Scenario(_native.Scenario.from_toml(text))


def _before_gl(backend: str) -> None:
    """Load triton's LLVM before Mesa's GL driver, when GL is asked for and triton is installed.

    Mesa's EGL opens its DRI driver ``RTLD_GLOBAL``, which puts Mesa's libLLVM in the process's
    global symbol scope; libtriton (imported by ``torch.optim``) exports its own LLVM with
    default visibility and, loaded after that, binds its LLVM calls to Mesa's and crashes
    (rc 139). Loaded first, its calls are bound to itself (Python loads extensions
    ``RTLD_NOW``). The default backend (``auto``) opens Vulkan, whose loader keeps lavapipe's
    LLVM private, and never needs this; ``backend="gl"`` (or ``SMC_SERVO_BACKEND=gl``) does.
    """
    choice = (backend or "auto").strip().lower()
    if choice == "auto":
        choice = os.environ.get("SMC_SERVO_BACKEND", "auto").strip().lower()
    if choice not in ("gl", "gles", "opengl") or "triton" in sys.modules:
        return
    if _util.find_spec("triton") is not None:
        import triton  # noqa: F401


def _check_int(name: str, v: Any, lo: int, hi: Optional[int] = None) -> int:
    """An integer argument in [lo, hi], else a ``ValueError`` naming it (never the
    ``OverflowError`` of a conversion to an unsigned integer)."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {v!r}")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        rng = f"≥ {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name}: expected an integer {rng}, got {v}")
    return v


def _optional_int(name: str, v: Any, lo: int, hi: Optional[int] = None) -> Optional[int]:
    return None if v is None else _check_int(name, v, lo, hi)


U64_MAX = 2**64 - 1


def _scenario(s: Union[Scenario, str]) -> Scenario:
    if isinstance(s, Scenario):
        return s
    if isinstance(s, str):
        if "\n" in s or s.endswith(".toml") or os.path.isfile(s):
            return Scenario.from_toml(s)
        return Scenario.builtin(s)
    raise TypeError(f"scenario: expected a Scenario or a name, got {type(s).__name__}")


class Run:
    """A finished run: ``log`` (column name → numpy array, or list of str for text columns),
    ``summary`` (what ``summary.json`` says), ``switches``, and ``dir`` when it was written."""

    def __init__(self, summary: Dict[str, Any], log: Dict[str, Any], dir: Optional[str]):
        self.summary = summary
        self.log = log
        self.dir = dir

    @property
    def switches(self) -> List[Dict[str, Any]]:
        """Every switch of the pre-compensator: ``{"t", "k", "from", "to"}``."""
        return list(self.summary.get("switches", []))

    @property
    def switch_sequence(self) -> List[int]:
        """The pre-compensator indices in the order used (``[0, 1, 2, 3, 0]`` in the paper)."""
        sw = self.switches
        first = sw[0]["from"] if sw else self.summary.get("final_q", 0)
        return [first] + [s["to"] for s in sw]

    @property
    def residual_rms(self) -> float:
        """RMS of the measured |e| over the last 10 s."""
        return self.summary["residual"]["rms_last_10s"]

    @property
    def health(self) -> Dict[str, Any]:
        """How the run went: ``{"status": "ok" | "degraded" | "failed", "reasons": [...]}``."""
        return self.summary["health"]

    @property
    def true_rms(self) -> float:
        """RMS of the true error |y_true − y_m| over the last 10 s; NaN when the target was never
        measured (``summary.json`` writes null: there is no reference to be off from)."""
        v = self.summary["true_error"]["rms_last_10s"]
        return float("nan") if v is None else v

    def to_pandas(self):
        """The log as a pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.log)

    def __repr__(self) -> str:
        return (
            f"Run({self.summary['scenario']!r}, {self.summary['controller']}, {self.summary['measurement']}: "
            f"switches {self.switch_sequence}, true-error RMS {self.true_rms:.3f})"
        )


def run(
    scenario: Union[Scenario, str] = "paper",
    measurement: Optional[str] = None,
    out: Optional[PathLike] = None,
    backend: str = "auto",
    force: bool = False,
) -> Run:
    """Run a scenario's closed loop, as ``smc-servo run`` does.

    ``measurement``: ``"rendered"`` (render and track every frame; the visual servo's default)
    or ``"ideal"`` (the exact output plus the scenario's noise; no GPU). ``out``: a folder to
    write ``log.csv``, ``summary.json`` and the figures into (default: none kept). The GIL is
    released while it runs; Ctrl-C stops it cleanly and raises KeyboardInterrupt. Rendered runs
    (and sweeps) share one GPU device per backend for the life of the process, opened by the
    first: run after run pays neither its opening nor the driver's first draws again.
    """
    sc = _scenario(scenario)
    if measurement != "ideal":
        _before_gl(backend)
    summary, log, d = _native.run(
        sc._inner, measurement, None if out is None else os.fspath(out), backend, force
    )
    s = json.loads(summary)
    m = s.get("monitor")
    if m is not None and not m["settled"]:
        import warnings

        warnings.warn(_native.unsettled_warning(m["unsettled_cycles"]), RuntimeWarning, stacklevel=2)
    return Run(s, log, None if d is None else str(d))


class Sweep:
    """A finished sweep: ``results`` and ``summary`` (column → array or list), ``dir``."""

    def __init__(self, results: Dict[str, Any], summary: Dict[str, Any], dir: Optional[str]):
        self.results = results
        self.summary = summary
        self.dir = dir

    def to_pandas(self):
        """``results`` as a pandas DataFrame (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(self.results)

    def __len__(self) -> int:
        return len(self.results.get("run", []))


def sweep(
    plan: PathLike,
    out: Optional[PathLike] = None,
    jobs: Optional[int] = None,
    batch: Optional[int] = None,
    backend: str = "auto",
    force: bool = False,
) -> Sweep:
    """Run a sweep plan (TOML text or a file; the format of ``smc-servo sweep``) on all cores.
    Returns its ``results.csv`` and ``summary.csv`` as columns."""
    jobs, batch = _optional_int("jobs", jobs, 1, 4096), _optional_int("batch", batch, 1, 2**32)
    _before_gl(backend)
    results, summary, d = _native.sweep(
        os.fspath(plan), None if out is None else os.fspath(out), jobs, batch, backend, force
    )
    return Sweep(results, summary, None if d is None else str(d))


class Renderer:
    """The camera's frames of a scenario's scene (``with Renderer(sc) as r: ...``)."""

    def __init__(self, scenario: Union[Scenario, str] = "paper", backend: str = "auto"):
        _before_gl(backend)
        self._inner = _native.Renderer(_scenario(scenario)._inner, backend)

    def render(
        self,
        theta: Optional[Sequence[float]] = None,
        psi: Optional[float] = None,
        noise: Optional[float] = None,
        seed: Optional[int] = None,
        frame: int = 0,
    ) -> np.ndarray:
        """The frame at joint angles ``theta`` (rad) and camera angle ``psi`` (rad) — defaults:
        the scenario's θ(0) and ψ(0) — with image noise σ ``noise`` (grey levels) drawn for
        ``seed`` and ``frame``: a ``(height, width, 4)`` uint8 RGBA array."""
        seed, frame = _optional_int("seed", seed, 0, U64_MAX), _check_int("frame", frame, 0, U64_MAX)
        return self._inner.render(_pair(theta), psi, noise, seed, frame)

    def truth(
        self,
        theta: Optional[Sequence[float]] = None,
        psi: Optional[float] = None,
        noise: Optional[float] = None,
        seed: Optional[int] = None,
        frame: int = 0,
    ) -> Dict[str, Any]:
        """The ground truth of that frame (the command line's sidecar): ``kp``, ``y0``,
        ``disc_px_true`` (the analytic centroid K_p x + y₀), the pose and the noise."""
        seed, frame = _optional_int("seed", seed, 0, U64_MAX), _check_int("frame", frame, 0, U64_MAX)
        return json.loads(self._inner.truth(_pair(theta), psi, noise, seed, frame))

    @property
    def adapter(self) -> str:
        """The GPU adapter, in words."""
        return self._inner.adapter

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._inner.closed

    def close(self) -> None:
        """Release the GPU; later calls raise RuntimeError."""
        self._inner.close()

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _pair(theta: Optional[Sequence[float]]) -> Optional[Tuple[float, float]]:
    if theta is None:
        return None
    t = [float(x) for x in theta]
    if len(t) != 2:
        raise ValueError(f"theta: expected two joint angles, got {len(t)}")
    return (t[0], t[1])


def track(
    images: Union[np.ndarray, Sequence[np.ndarray]],
    init: Optional[Sequence[float]] = None,
    window: int = 100,
    threshold: Optional[int] = None,
) -> Dict[str, Any]:
    """Track the red disc through images in order (the tracker of ``smc-servo track``):
    ``images`` is a sequence of ``(height, width, 3 or 4)`` uint8 arrays, or one array of
    shape ``(n, height, width, channels)``. Returns ``cx``, ``cy`` (px; NaN where lost),
    ``m00`` and ``status`` (``acquired``, ``ok`` or ``lost``) per image."""
    window = _check_int("window", window, 1, 2**32 - 1)
    threshold = _optional_int("threshold", threshold, 0, 255)
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = [images]
    arrays = []
    for i, im in enumerate(images):
        a = np.asarray(im)
        if a.dtype != np.uint8:
            raise ValueError(f"images[{i}]: expected uint8 pixels, got {a.dtype}")
        arrays.append(a)
    cx, cy, m00, status = _native.track(arrays, None if init is None else _pair(init), window, threshold)
    return {"cx": np.asarray(cx), "cy": np.asarray(cy), "m00": np.asarray(m00, dtype=np.uint64), "status": status}


from .rig import Arm, ExternalLoop, JointCommand, Reading, Servo, ServoStep, Track, Tracker  # noqa: E402

def __getattr__(name: str):
    # `smc_servo.sb3` without `import smc_servo.sb3` first (it needs stable-baselines3, so it
    # is not imported with the package).
    if name in ("sb3", "env", "vector", "policies"):
        import importlib

        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'smc_servo' has no attribute {name!r}")


if _util.find_spec("gymnasium") is not None:  # The Gymnasium environment, when installed.
    from .env import register as _register

    _register()
