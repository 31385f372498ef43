"""Your own rig: the project's controller, tracker and arm map for a camera and an arm that are
not the project's (a real robot, another simulator), and the loop around them.

- :class:`Servo` — a scenario's controller (the paper's ``smc`` by default: reference model,
  unit vector control, pre-compensators, monitoring function) with the lost-target policy
  (hold, coast, probe, resume), stepped by you: ``step(t, y)`` → :class:`ServoStep`.
- :class:`Tracker` — the 100×100 window tracker's state machine, one frame at a time:
  ``update(frame)`` reads only the window it asked for out of your frame.
- :class:`Arm` — the planar arm's forward map, Jacobian and the Cartesian → joint map of the
  paper's (19) with damped least squares near singularities and the joint-speed limit.
- :class:`ExternalLoop` — the project's loop with your camera (``measure``) and arm
  (``actuate``) as callbacks: its timing and latency, the servo, ``log.csv``,
  ``summary.json`` and the figures (``smc-servo plot`` works on its folder).

The image convention is the paper's (21): y = K_p x + y₀ with the world's z axis pointing
*away from the camera*, so det K_p > 0. A camera above a z-up world sees the arm mirrored
(det K_p < 0): no pre-compensator of the paper's set works, and the servo says so
(``ServoStep.unsettled_cycles`` ≥ 2, a ``RuntimeWarning``, ``summary["monitor"]["settled"]``
false). Put the arm's frame so that its z axis points away from the camera (for a camera
looking down: joint axes along −z, y = −world y), or flip the image.

A loop of your own, in ten lines::

    sc = smc_servo.Scenario.builtin("paper")
    servo, tracker, arm = smc_servo.Servo(sc), smc_servo.Tracker.for_scenario(sc), sc.arm
    t0 = time.monotonic()
    while running:
        frame = camera.grab()                        # (480, 640, 3) uint8
        t = time.monotonic() - t0
        track = tracker.update(frame)                # only the 100×100 window is read
        step = servo.step(t, track.centroid)         # None when lost: hold, coast, resume
        v = arm.cartesian_to_joint(robot.joints(), step.u).v   # rad/s, DLS + speed limit
        robot.set_joint_velocities(v)
"""

from __future__ import annotations

import numbers
import os
import warnings
from typing import Any, Callable, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native

__all__ = ["Servo", "ServoStep", "Tracker", "Track", "Arm", "JointCommand", "Reading", "ExternalLoop"]

ServoStep = _native.ServoStep
Track = _native.Track


class JointCommand(NamedTuple):
    """A Cartesian command turned into joint rates (:meth:`Arm.cartesian_to_joint`)."""

    v: np.ndarray
    """Joint velocities θ̇, rad/s."""
    saturated: bool
    """The joint-speed limit scaled the command down (its direction kept)."""
    damped: bool
    """The arm was near a singularity: damped least squares replaced J⁻¹."""


class Reading(NamedTuple):
    """What a rig's camera gives for one sample (what :class:`ExternalLoop`'s ``measure``
    returns; a plain ``y``, ``None`` or a :class:`Track` will do too)."""

    y: Optional[Sequence[float]]
    """The measured output (for the visual servo: the disc's centroid, px); None when lost."""
    status: str = "ok"
    """``"acquired"``, ``"ok"``, ``"lost"``, ``"dropped"`` or ``"ideal"``."""
    ambiguous: bool = False
    """Lost because look-alikes cannot be told apart yet (before the first acquisition): the
    servo probes."""
    true_y: Optional[Sequence[float]] = None
    """The true output, when the rig knows it (a simulator): for the true and tracking errors."""
    theta: Optional[Sequence[float]] = None
    """The arm's joint angles, rad (for the log)."""
    psi: Optional[float] = None
    """The camera's angle about its optical axis, rad, when the rig knows it (for the log)."""


def _time(name: str, t: Any) -> float:
    if isinstance(t, (bool, np.bool_)) or not isinstance(t, numbers.Real):
        raise ValueError(f"{name}: expected a number of seconds, got {t!r}")
    return float(t)


def _vector(name: str, y: Any, n: int) -> list:
    try:
        a = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {y!r}") from None
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} numbers, got shape {a.shape}")
    return a.tolist()


class Servo:
    """A scenario's controller with the lost-target policy, stepped by you.

    ``step(t, y)`` takes the measured output at time ``t`` (s, non-decreasing; for the visual
    servo the disc's centroid in px) or ``None`` when the target was lost, and returns a
    :class:`ServoStep`: the command ``u`` (mm/s, the disc's Cartesian velocity), the reference
    ``ym``, the error ``e`` and ``e_norm``, the monitoring function ``phi_m``, the
    pre-compensator index ``q``, the switch count ``k``, the modulation ``rho``, ``switched``
    (and ``switch`` = (t, k, from, to)), ``status`` (``"tracking"``, ``"holding"``,
    ``"coasting"``, ``"waiting"``, ``"probing"``), ``resumed``, ``unsettled_cycles`` and
    ``unanswered`` (the measured output stopped answering the commands — it stands still where
    they should have moved it, as a look-alike where the target vanished does: call your
    :meth:`Tracker.doubt`) and, while lost, ``predicted`` (where the dead reckoning puts the
    output at the next sample: give it to :meth:`Tracker.expect`).

    While lost it *holds* (no switching decision, the reference runs on, u = 0 at the loss's
    first sample), then *coasts* on the mean of the last 0.3 s of commands for up to
    ``loss.coast`` s; the first measurement after a loss of at least ``loss.resume_after`` s
    *resumes* (the reference starts again at y, the monitor is re-armed; q and k are kept).
    Before the first measurement it waits (u = 0), or probes with ``ambiguous=True``.

    The command computed at t should act on your arm as soon as it can: the scenario's
    ``timing.latency`` (35 ms in the paper) is what ``smc-refined`` assumes it takes. The
    same steps as ``smc_servo.run`` gives its controller, bit for bit, for the same
    measurements.
    """

    __slots__ = ("_inner", "_warned")

    def __init__(self, scenario: Any = "paper"):
        from . import _scenario

        self._inner = _native.Servo(_scenario(scenario)._inner)
        self._warned = False

    def step(self, t: float, y: Optional[Sequence[float]] = None, *, ambiguous: bool = False) -> "ServoStep":
        """The command for the measurement ``y`` at time ``t`` (None: lost)."""
        if not isinstance(t, float):
            t = _time("t", t)
        if y is not None and not (isinstance(y, (list, tuple)) and all(isinstance(v, float) for v in y)):
            y = _vector("y", y, self._inner.dim)
        s = self._inner.step(t, y, bool(ambiguous))
        if s.unsettled_cycles >= 2 and not self._warned:
            self._warned = True
            warnings.warn(_native.unsettled_warning(s.unsettled_cycles), RuntimeWarning, stacklevel=2)
        return s

    @property
    def dim(self) -> int:
        """The output (and command) dimension l."""
        return self._inner.dim

    @property
    def name(self) -> str:
        """The controller's kind (``"smc"``, ``"smc-refined"``, ...)."""
        return self._inner.name

    @property
    def period(self) -> float:
        """The sample period T = 1/fps it counts losses in, s."""
        return self._inner.period

    def __repr__(self) -> str:
        return f"Servo({self.name}, l = {self.dim}, T = {self.period:.4f} s)"


class Tracker:
    """The window tracker (the loop's own state machine): the red disc's centroid from image
    moments in an N×N window centred on the constant-velocity prediction, a whole-frame search
    for the first frame and after a loss, the mass, spread, jump and look-alike gates.

    ``update(frame)`` takes a whole ``(height, width, 3 or 4)`` uint8 frame and reads only the
    window it asked for (``next_window``) out of it — or the whole frame when it must search;
    ``update_window(pixels, origin)`` takes only the window's pixels. Each returns a
    :class:`Track`: ``centroid`` (px, None when lost), ``status`` (``"acquired"``, ``"ok"``,
    ``"lost"``), ``m00`` (the mass), ``reason`` (why it was lost), ``ambiguous`` and
    ``next_window`` ((x, y, w, h), or None: give it the whole next frame).
    """

    __slots__ = ("_inner",)

    def __init__(
        self,
        frame_size: Tuple[int, int] = (640, 480),
        window: int = 100,
        threshold: int = 40,
        follow_size: bool = False,
        min_mass: int = 2000,
        camera_fixed: bool = False,
    ):
        from . import _check_int

        w, h = (_check_int("frame_size", v, 1, 65535) for v in frame_size)
        self._inner = _native.Tracker(
            w,
            h,
            _check_int("window", window, 1, 2**32 - 1),
            _check_int("threshold", threshold, 0, 255),
            bool(follow_size),
            _check_int("min_mass", min_mass, 0, 2**64 - 1),
            bool(camera_fixed),
        )

    @staticmethod
    def for_scenario(scenario: Any) -> "Tracker":
        """The scenario's tracker (its frame size and ``[tracker]`` settings)."""
        from . import _scenario

        t = Tracker.__new__(Tracker)
        t._inner = _native.Tracker.for_scenario(_scenario(scenario)._inner)
        return t

    @staticmethod
    def _pixels(name: str, a: Any) -> np.ndarray:
        a = np.asarray(a)
        if a.dtype != np.uint8:
            raise ValueError(f"{name}: expected uint8 pixels, got {a.dtype}")
        if a.ndim != 3 or a.shape[2] not in (3, 4):
            raise ValueError(f"{name}: expected a (height, width, 3 or 4) uint8 array, got shape {a.shape}")
        return a

    def update(self, frame: np.ndarray) -> "Track":
        """Track the disc in the next whole frame."""
        return self._inner.update(self._pixels("frame", frame))

    def update_window(self, pixels: np.ndarray, origin: Tuple[int, int]) -> "Track":
        """Track the disc in the next frame's window: ``pixels`` are the frame's from ``origin``
        = (x, y) (normally ``next_window``'s rectangle, e.g. ``frame[y:y+h, x:x+w]``)."""
        from . import _check_int

        x, y = (_check_int("origin", v, 0, 2**31) for v in origin)
        return self._inner.update_window(self._pixels("pixels", pixels), (x, y))

    def start_at(self, x: float, y: float) -> None:
        """Start with a window centred at (x, y) px instead of a whole-frame search."""
        self._inner.start_at(float(x), float(y))

    def doubt(self) -> None:
        """Doubt the target followed (``ServoStep.unanswered``): the next frames are searched
        whole, and a candidate — that one too — is taken only once it moves with the servo's
        probe while the others stand still (those frames are lost and ``ambiguous``)."""
        self._inner.doubt()

    def expect(self, at: Optional[Tuple[float, float]]) -> None:
        """Where the servo's dead reckoning puts the lost target this frame
        (``ServoStep.predicted`` of the last step; None: nowhere): the next re-acquisition
        prefers a candidate there and refuses one left behind where the target vanished. With
        ``camera_fixed=True`` (a camera that does not turn) only a candidate within 7.5 px
        (+ 0.1 px a lost frame) of it is taken; one elsewhere is watched until it moves like the
        reckoned target. Call before ``update`` / ``update_window``; it holds for one frame."""
        self._inner.expect(None if at is None else (float(at[0]), float(at[1])))

    @property
    def threshold(self) -> int:
        """The redness threshold τ in use, grey levels: the one given, or lower in a dark frame
        where nothing weighs at it (set from the frame's redness, until the light is back)."""
        return self._inner.threshold

    @property
    def next_window(self) -> Optional[Tuple[int, int, int, int]]:
        """(x, y, w, h) of the window the next frame is measured in; None: the whole frame."""
        return self._inner.next_window

    @property
    def prediction(self) -> Optional[Tuple[float, float]]:
        """The predicted centroid (constant velocity), px."""
        return self._inner.prediction

    @property
    def frame_size(self) -> Tuple[int, int]:
        """(width, height), px."""
        return self._inner.frame_size

    def __repr__(self) -> str:
        w, h = self.frame_size
        return f"Tracker({w}×{h}, window {self._inner.window}, threshold {self._inner.threshold})"


class Arm:
    """The planar two-link arm (base at the origin, link lengths ``l1``, ``l2`` mm): the forward
    map x = f(θ) (the wrist, where the disc is), its Jacobian J(θ), and the paper's (19)
    v = J(θ)⁻¹ u with damped least squares below ``singular_threshold`` of |sin θ₂| and the
    whole vector scaled down to ``max_joint_speed`` rad/s."""

    __slots__ = ("_inner",)

    def __init__(
        self, l1: float = 300.0, l2: float = 250.0, max_joint_speed: float = 2.0, singular_threshold: float = 0.05
    ):
        self._inner = _native.Arm(float(l1), float(l2), float(max_joint_speed), float(singular_threshold))

    @staticmethod
    def _wrap(native: "_native.Arm") -> "Arm":
        a = Arm.__new__(Arm)
        a._inner = native
        return a

    def forward(self, theta: Sequence[float]) -> np.ndarray:
        """The wrist (disc centre) in mm at joint angles θ (rad)."""
        return self._inner.forward(_vector("theta", theta, 2))

    def elbow(self, theta: Sequence[float]) -> np.ndarray:
        """The elbow in mm."""
        return self._inner.elbow(_vector("theta", theta, 2))

    def jacobian(self, theta: Sequence[float]) -> np.ndarray:
        """J(θ) = ∂f/∂θ, mm/rad (2×2)."""
        return self._inner.jacobian(_vector("theta", theta, 2))

    def cartesian_to_joint(self, theta: Sequence[float], u: Sequence[float]) -> JointCommand:
        """The joint rates (rad/s) that move the wrist at ``u`` (mm/s) from θ (19)."""
        v, saturated, damped = self._inner.cartesian_to_joint(_vector("theta", theta, 2), _vector("u", u, 2))
        return JointCommand(v, saturated, damped)

    def manipulability(self, theta: Sequence[float]) -> float:
        """|det J| / (l₁ l₂) = |sin θ₂|."""
        return self._inner.manipulability(_vector("theta", theta, 2))

    @property
    def l1(self) -> float:
        return self._inner.l1

    @property
    def l2(self) -> float:
        return self._inner.l2

    @property
    def max_joint_speed(self) -> float:
        return self._inner.max_joint_speed

    @property
    def singular_threshold(self) -> float:
        return self._inner.singular_threshold

    def __repr__(self) -> str:
        return f"Arm(l1={self.l1}, l2={self.l2}, max_joint_speed={self.max_joint_speed})"


_STATUSES = ("ideal", "acquired", "ok", "lost", "dropped")


def _reading(r: Any, dim: int) -> tuple:
    """What ``measure`` returned, as the native loop's tuple."""
    if r is None:
        return (None, "lost", False, None, None, None)
    if isinstance(r, Track):
        c = r.centroid
        return (None if c is None else [c[0], c[1]], r.status, r.ambiguous, None, None, None)
    if not isinstance(r, Reading):
        return (_vector("measure: y", r, dim), "ok", False, None, None, None)
    y = r.y
    if isinstance(y, Track):
        r = r._replace(y=None if y.centroid is None else y.centroid, status=y.status, ambiguous=y.ambiguous)
    status = r.status if r.y is not None or r.status not in ("ok", "acquired") else "lost"
    if status not in _STATUSES:
        raise ValueError(f"measure: status: expected one of {', '.join(_STATUSES)}, got {status!r}")
    return (
        None if r.y is None else _vector("measure: y", r.y, dim),
        status,
        bool(r.ambiguous),
        None if r.true_y is None else _vector("measure: true_y", r.true_y, dim),
        None if r.theta is None else _vector("measure: theta", r.theta, 2),
        None if r.psi is None else float(r.psi),
    )


def _flags(r: Any) -> Tuple[bool, bool]:
    if r is None:
        return (False, False)
    if hasattr(r, "saturated") and hasattr(r, "damped"):
        return (bool(r.saturated), bool(r.damped))
    if isinstance(r, tuple) and len(r) == 2:
        return (bool(r[0]), bool(r[1]))
    raise ValueError(f"actuate: expected None, a JointCommand or (saturated, damped), got {r!r}")


class ExternalLoop:
    """The project's loop around your camera and arm.

    ``measure(t, frame)`` is called at each sample (t = frame / fps s from the start) and
    returns what the camera gives: a :class:`Reading`, a :class:`Track`, the measured ``y``,
    or None (lost). ``actuate(t0, t1, u)`` moves the arm with the command ``u`` (mm/s) held from
    t0 to t1: the loop calls it for each piece of a period over which one command acts, the
    command computed at sample n acting from t_n + ``timing.latency`` — for a simulated rig,
    integrate your arm over [t0, t1); a real rig whose latency is physical runs with the
    scenario's ``timing.latency = 0`` and sends ``u`` at once. It may return the
    :class:`JointCommand` it applied (its ``saturated`` and ``damped`` go into the log).
    ``doubt()``, if given (your :meth:`Tracker.doubt`), is called when the measured output
    stops answering the commands (``ServoStep.unanswered``: a look-alike where the target
    vanished, most likely).

    :meth:`run` steps the scenario's :class:`Servo` for ``duration`` s and writes ``log.csv``,
    ``summary.json`` and ``plots/`` into ``out`` (a temporary folder when None) as
    ``smc_servo.run`` does; θ, ψ and the true centroid are logged where the reading gives them,
    and the true error is computed only where it gives ``true_y``.
    """

    def __init__(
        self,
        scenario: Any,
        measure: Callable[[float, int], Any],
        actuate: Callable[[float, float, np.ndarray], Any],
        out: Optional[Union[str, "os.PathLike[str]"]] = None,
        force: bool = False,
        doubt: Optional[Callable[[], Any]] = None,
    ):
        from . import _scenario

        if not callable(measure):
            raise ValueError(f"measure: expected a callable, got {type(measure).__name__}")
        if not callable(actuate):
            raise ValueError(f"actuate: expected a callable, got {type(actuate).__name__}")
        if doubt is not None and not callable(doubt):
            raise ValueError(f"doubt: expected a callable or None, got {type(doubt).__name__}")
        self.doubt = doubt
        self.scenario = _scenario(scenario)
        self.measure, self.actuate, self.out, self.force = measure, actuate, out, bool(force)

    def run(self) -> Any:
        """Run it: a :class:`smc_servo.Run` (log columns, summary, switches, ``dir``)."""
        import json

        from . import Run

        dim = Servo(self.scenario).dim
        summary, log, d = _native.run_rig(
            self.scenario._inner,
            lambda t, n: _reading(self.measure(t, n), dim),
            lambda t0, t1, u: _flags(self.actuate(t0, t1, u)),
            None if self.out is None else os.fspath(self.out),
            self.force,
            self.doubt,
        )
        s = json.loads(summary)
        m = s.get("monitor")
        if m is not None and not m["settled"]:
            warnings.warn(_native.unsettled_warning(m["unsettled_cycles"]), RuntimeWarning, stacklevel=2)
        return Run(s, log, None if d is None else str(d))

