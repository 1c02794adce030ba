"""Controller interfaces and composition.

A ``TorqueLaw`` maps (measurement, reference) to a torque [N m]; torque laws add up with
``TorqueSum``. A ``Controller`` maps (measurement, reference) to a ``Command`` for the plant
(actuator units) and may own state, cleared by ``reset``. The same objects run in
``simulate``, in the hardware loop and in tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from jointlab.errors import JointlabError
from jointlab.signals import Command, JointState, Reference

if TYPE_CHECKING:
    from jointlab.signals import Value


@runtime_checkable
class TorqueLaw(Protocol):
    """A torque-level law: ``torque(meas, ref) -> N m`` (a float for one period's
    measurement and reference; an array where they hold arrays with a batch axis)."""

    def torque(self, meas: JointState, ref: Reference) -> Value: ...


@runtime_checkable
class LinearTorqueLaw(Protocol):
    """A torque law that also gives its linearisation about an operating angle [rad]
    (``TorqueGains``), for the loop margins."""

    def torque(self, meas: JointState, ref: Reference) -> Value: ...

    def linearize(self, theta_op: float) -> TorqueGains: ...


class NotLinear(JointlabError):
    """A block in the loop has no linearisation (``linearize``), so no margins."""


def linearize_law(law: TorqueLaw, theta_op: float) -> TorqueGains:
    """``law.linearize(theta_op)`` (a ``LinearTorqueLaw``); raises NotLinear naming the law
    if it has none. (Not a runtime ``isinstance`` of the protocol: that costs ~25 us, as much
    as the rest of a law's linearisation.)"""
    try:
        linearize = law.linearize  # type: ignore[attr-defined]
    except AttributeError:
        raise NotLinear(f"torque law {type(law).__name__} has no linearize()") from None
    gains: TorqueGains = linearize(theta_op)
    return gains


@runtime_checkable
class Controller(Protocol):
    """An actuator-level controller: ``step(meas, ref) -> Command``; ``reset()`` clears state."""

    def reset(self) -> None: ...

    def step(self, meas: JointState, ref: Reference) -> Command: ...


@runtime_checkable
class ExplicitStateController(Protocol):
    """A controller whose state is a record apart from its parameters:
    ``update(state, meas, ref) -> (state, Command)`` leaves the object unchanged, and
    ``initial_state()`` is the state after a reset. Its ``reset`` / ``step`` (the
    ``Controller`` interface) hold that state in the object. A compiled path takes the
    initial state from the block and runs the block's own numeric core."""

    def initial_state(self) -> Any: ...

    def update(self, state: Any, meas: JointState, ref: Reference) -> tuple[Any, Command]: ...


class HoldsState:
    """``reset`` / ``step`` of an ``ExplicitStateController`` in one place: ``update`` folded
    over the periods, the state held in ``_state`` (a field of the block)."""

    _state: Any

    def initial_state(self) -> Any:
        raise NotImplementedError

    def update(self, state: Any, meas: JointState, ref: Reference) -> tuple[Any, Command]:
        raise NotImplementedError

    def reset(self) -> None:
        """Back to ``initial_state()``."""
        self._state = self.initial_state()

    def step(self, meas: JointState, ref: Reference) -> Command:
        """``update`` from the held state; the new state is held."""
        self._state, cmd = self.update(self._state, meas, ref)
        return cmd


@dataclass(frozen=True)
class FeedForwardTorque:
    """tau_des = ref.tau_ff: the desired torque passed straight through [N m]."""

    def torque(self, meas: JointState, ref: Reference) -> Value:
        return ref.tau_ff

    def linearize(self, theta_op: float) -> TorqueGains:
        """No feedback: all gains 0."""
        return TorqueGains()


@dataclass(frozen=True)
class TorqueSum:
    """The sum of several torque laws [N m]."""

    laws: tuple[TorqueLaw, ...]

    def torque(self, meas: JointState, ref: Reference) -> Value:
        total: Value = 0.0
        for law in self.laws:
            total += law.torque(meas, ref)
        return total

    def linearize(self, theta_op: float) -> TorqueGains:
        """The sum of the laws' linearisations at theta_op [rad]."""
        total = TorqueGains()
        for law in self.laws:
            total = total + linearize_law(law, theta_op)
        return total


@dataclass(frozen=True)
class TorqueGains:
    """A torque law linearised about an operating angle: d tau_des / d[theta, theta_dot, tau]
    of the measured state [N m/rad, N m s/rad, N m/N m]. ``position_loop``: the law closes a
    position/velocity loop (a ``PositionVelocity`` with a gain above 0)."""

    theta: float = 0.0
    theta_dot: float = 0.0
    tau: float = 0.0
    position_loop: bool = False

    def __add__(self, other: TorqueGains) -> TorqueGains:
        return TorqueGains(self.theta + other.theta, self.theta_dot + other.theta_dot,
                           self.tau + other.tau, self.position_loop or other.position_loop)
