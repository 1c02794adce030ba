"""The robot path for a limb: N joints in one packet, served, driven and logged together.

* ``LimbServer``: ``serve-sim --robot NAME`` (a ``jointlab.limbs`` plant stepped in real
  time, its joints' sensors, ``plant.joint_sensing``, applied once, on the server, seeded
  with the scenario's seed: the draws ``simulate_limb`` uses for that seed, period for
  period, so on the lockstep clock a run meets the simulation's noise). It holds one or
  more scenarios (a plant and the disturbance that acts on it: an experiment's cases with
  their hands and forces);
  the client's ``LRESET`` names which one, and the disturbance's joint torques act on the
  simulated limb every plant period, on the server, with its time counted from the reset,
  exactly as ``simulate_limb`` applies them. Its contact sensor (the disturbance's force
  [N] and point [m]) goes back in every measurement.
* ``LimbUdpDriver`` / ``LimbInProcessDriver``: the ``Driver`` interface with (n,) arrays
  (``n_joints`` > 1): ``read`` gives a ``JointState`` of arrays, ``write`` takes the (n,)
  commands, ``held_command`` gives them back, ``contact`` holds the last contact sensor
  reading (force [N], point [m]: NaN where the joint server has none).

Sessions, sequence numbers, CRC, HMAC and the one-owner rule are the single joint's
(``jointlab.hw.server``, ``jointlab.hw.protocol``); a ``STOP`` stops every joint.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from jointlab.errors import JointlabError, check_range
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.identity import NO_MODEL, JointIdentity, check_offer, identity_of
from jointlab.hw.protocol import (
    ARM,
    CONTACT_FIELDS,
    END,
    END_BAD_CASE,
    F_HOLD,
    F_STOPPED,
    F_TAKEOVER,
    HELLO,
    LCHALLENGE,
    LCMD,
    LMEAS,
    LRESET,
    STOP,
    VERSION,
    Encoder,
    Packet,
    PacketFilter,
    max_packet,
)
from jointlab.hw.server import JointServer
from jointlab.hw.server_session import COOKIE_SLOT_S
from jointlab.hw.udp import UdpDriver
from jointlab.sensing import LimbSensorStream, limb_sensor_stream
from jointlab.signals import JointState, Start


def is_limb(plant: Any) -> bool:
    """Whether ``plant`` is a limb (``jointlab.limbs.chain.LimbPlant``: N joints)."""
    return getattr(plant, "family", "") == "limb"


@dataclass
class Scenario:
    """What a limb server serves after an ``LRESET`` naming it: a plant and its disturbance
    (an object with ``reset()``, ``torque(t, plant)`` [N m per joint], ``last_force`` [N]
    and ``last_point`` [m]; None: none) and the seed of its run (the plant's noise and its
    joints' sensors, as ``simulate_limb``'s seed; None: the sensors' stream 0)."""

    label: str
    plant: Any
    disturbance: Any = None
    seed: int | None = None


def no_contact() -> np.ndarray:
    """A contact sensor reading of a joint server without one: six NaN."""
    return np.full(CONTACT_FIELDS, math.nan)


def warm_up_plant(plant: Any, steps: int = 3) -> None:
    """Step a limb plant a few periods and reset it: its compiled cores (numba) are
    compiled or loaded now, not in the first periods of a session (where they would stall
    the real-time loop for tens to hundreds of ms)."""
    plant.reset()
    for _ in range(steps):
        plant.step(plant.safe_command(), None)
    plant.reset()


def warm_up(case: Any, controller: Any) -> None:
    """Run the controller once on the case's start (and its plant a few periods), then
    reset both: the first real cycle finds everything compiled."""
    x0 = case.x0
    meas = case.plant.reset(*((None, None, None) if x0 is None else
                              (x0.theta, x0.theta_dot, x0.tau)))
    ref = case.reference.sample(np.zeros(1))
    n = len(case.plant.joints)
    r = [np.broadcast_to(np.asarray(getattr(ref, f), float), (n, 1))[:, 0].copy()
         for f in ("theta", "theta_dot", "theta_ddot", "tau_ff")]
    from jointlab.signals import Reference

    controller.reset()
    controller.step(meas, Reference(*r))
    controller.reset()
    warm_up_plant(case.plant)


def checked_commands(u: Any, n: int) -> np.ndarray:
    """u as (n,) finite commands; JointlabError otherwise (the monitor stops first)."""
    a = np.asarray(u, float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise JointlabError(f"command u={u!r}: expected {n} finite values, one per joint")
    return a


def contact_of(disturbance: Any) -> np.ndarray:
    """(force [N], point [m]) of a disturbance's last call; NaN without one."""
    if disturbance is None:
        return no_contact()
    return np.concatenate([np.asarray(disturbance.last_force, float),
                           np.asarray(disturbance.last_point, float)])


class PeriodForces:
    """A limb disturbance's joint torques [N m] over each plant period of dt [s], from the
    state at the period's start, each computed once. A loop asks for the next period's right
    after a step (``stepped``), so the contact the sensor reads beside that measurement is the
    force of the state it reports (as ``simulate_limb`` logs it on that row, not the last
    period's), and the next step applies that same value: the disturbance is called with the
    same arguments in the same order as in ``simulate_limb``. Without a disturbance: None, and
    the contact six NaN."""

    def __init__(self, disturbance: Any, plant: Any, dt: float) -> None:
        self.disturbance, self.plant, self.dt = disturbance, plant, dt
        self.contact = no_contact()
        self._k: int | None = None
        self._tau: Any = None

    def start(self) -> np.ndarray:
        """After the plant's reset: the disturbance reset and the contact at the start state
        (``simulate_limb``'s first row)."""
        self._k = None
        if self.disturbance is not None:
            self.disturbance.reset()
            self.over(0)
            self.contact = contact_of(self.disturbance)
        return self.contact

    def over(self, k: int) -> Any:
        """The joint torques over period k (None without a disturbance)."""
        if self.disturbance is not None and self._k != k:
            self._k, self._tau = k, self.disturbance.torque(k * self.dt, self.plant)
        return self._tau

    def stepped(self, k_next: int) -> np.ndarray:
        """After the step into period ``k_next``: its force computed; the contact then."""
        if self.disturbance is not None:
            self.over(k_next)
            self.contact = contact_of(self.disturbance)
        return self.contact


def limb_identity(plants: Sequence[Any]) -> JointIdentity:
    """The identity a limb server offers: its first scenario's plant's, with the model
    digest only where every scenario's plant has the same model (else ``NO_MODEL``: the
    client's case names its scenario only later, in its ``LRESET``)."""
    ids = [identity_of(p) for p in plants]
    first = ids[0]
    if any(i.model != first.model for i in ids):
        return dataclasses.replace(first, model=NO_MODEL)
    return first


class LimbServer(JointServer):
    """``JointServer`` for a limb of ``scenarios[0].plant.n`` joints (every scenario's plant
    drives the same joints); see the module docstring."""

    def __init__(self, scenarios: Sequence[Scenario], host: str = "127.0.0.1", port: int = 0,
                 key: bytes | None = None, watchdog_ticks: int = 20,
                 max_catch_up: int = 1000, max_reads: int = 64, verify_budget: int = 16,
                 log: TextIO | None = None, lockstep: bool = False) -> None:
        if not scenarios:
            raise JointlabError("a limb server needs at least one scenario")
        joints = tuple(scenarios[0].plant.joints)
        for s in scenarios:
            if tuple(s.plant.joints) != joints:
                raise JointlabError(f"scenario {s.label!r} drives {s.plant.joints}, not "
                                    f"{joints}")
        self.scenarios = list(scenarios)
        for s in self.scenarios:
            warm_up_plant(s.plant)
        self.scenario = self.scenarios[0]
        self.n = len(joints)
        # each scenario's joints' sensors (None: ideal), restarted at every reset
        self._streams = [limb_sensor_stream(s.plant, s.seed) for s in self.scenarios]
        self._limb_sensors: LimbSensorStream | None = self._streams[0]
        self._first: Any = None
        super().__init__(self.scenario.plant, host, port, key, watchdog_ticks, max_catch_up,
                         max_reads, verify_budget, log, lockstep)
        self.filter = PacketFilter((LCMD, STOP, LRESET, ARM, HELLO), key, pass_nonfinite=True,
                                   open_types=(HELLO, LRESET, ARM), joints=self.n)
        self.enc = Encoder(key, payload=self.filter.payload)
        self.max_packet = max_packet(self.filter.payload)
        self.contact = no_contact()
        self._forces = PeriodForces(self.scenario.disturbance, self.plant, self.plant.dt)
        self.identity = limb_identity([s.plant for s in self.scenarios])

    def _initial_reset(self) -> None:
        self._first = self._sensed_start(self.plant.reset(seed=self.scenario.seed))

    def _sensed_start(self, meas: JointState) -> JointState:
        """The first measurement after a reset, through the joints' sensors (they start on
        it and take period 0's sample, as ``simulate_limb``'s first period)."""
        if self._limb_sensors is None:
            return meas
        self._limb_sensors.start(meas)
        return self._limb_sensors.read(meas)

    def _start_meas(self):
        return self._first

    def _open(self, pkt: Packet, addr) -> bool:
        if pkt.ptype == LRESET and not 0 <= pkt.values[-2] < len(self.scenarios) and \
                self._offered(addr, pkt.values[-1], pkt.session):
            # (an id this server offered: only then is it told; anything else is dropped
            # by JointServer._open as a replay or forgery)
            self._reply(END, (END_BAD_CASE,), addr, pkt.session)
            return False
        if pkt.ptype == LRESET and not 0 <= pkt.values[-2] < len(self.scenarios):
            self._unaccept("stale")
            return False
        return super()._open(pkt, addr)

    def _reset_plant(self, pkt: Packet) -> None:
        n, v = self.n, pkt.values
        self.scenario = self.scenarios[int(v[-2])]
        self._limb_sensors = self._streams[int(v[-2])]
        plant: Any = self.scenario.plant
        self.plant = plant
        th, om, tau = (np.asarray(v[i * n:(i + 1) * n], float) for i in range(3))
        self._first = self._sensed_start(plant.reset(th, om, None if pkt.flags & F_HOLD
                                                     else tau, seed=self.scenario.seed))
        self._forces = PeriodForces(self.scenario.disturbance, plant, plant.dt)
        self.contact = self._forces.start()
        self.u = self.plant.safe_command()

    def _command(self, pkt: Packet):
        u = np.asarray(pkt.values[:self.n], float)
        return u if bool(np.all(np.isfinite(u))) else None

    def _advance(self, u, n: int):
        plant: Any = self.plant
        meas = None
        for _ in range(n):
            meas = plant.step(u, self._forces.over(self.steps))
            if self._limb_sensors is not None:
                meas = self._limb_sensors.read(meas)
            self.steps += 1
        self.contact = self._forces.stepped(self.steps)
        return meas

    def _meas_packet(self, meas, u) -> bytes:
        vals = (*meas.theta.tolist(), *meas.theta_dot.tolist(), *meas.tau.tolist(),
                *np.asarray(u, float).tolist(), self.steps * self.plant.dt, self.ack_seq,
                self.ack_stamp, *self.contact.tolist())
        return self.enc.encode(LMEAS, vals, F_STOPPED if self.stopped else 0)

    def _challenge(self, addr, pkt: Packet) -> None:
        import time

        slot = int(time.monotonic() // COOKIE_SLOT_S)
        self._reply(LCHALLENGE, (self._offer(addr, pkt.session, slot), self.n,
                                 *self.identity.packed()), addr, pkt.session)


class LimbUdpDriver(UdpDriver):
    """A limb served over UDP (``serve-sim --robot``): ``UdpDriver`` with (n,) arrays.

    joints: the joint names, in the order the server serves them; case: the index of the
    server's scenario an ``LRESET`` asks for (an experiment's case)."""

    def __init__(self, host: str, port: int, joints: Sequence[str], key: bytes | None = None,
                 faults=None, period_s: float = 1e-3, take_over: bool = False,
                 case: int = 0, identity: JointIdentity | None = None) -> None:
        super().__init__(host, port, key, faults, period_s, "per joint", take_over, identity)
        self.joints = tuple(joints)
        self.n_joints = len(self.joints)
        self.case = int(check_range("case", case, 0, 2**31))
        self.filter = PacketFilter((LCHALLENGE, END, LMEAS), key, pass_nonfinite=True,
                                   session=self.nonce, joints=self.n_joints)
        self.enc = Encoder(key, payload=self.filter.payload)
        self.max_packet = max_packet(self.filter.payload)
        self.contact = no_contact()

    def _reset_packet(self, x0: Start) -> bytes:
        n = self.n_joints
        hold = x0.tau is None
        th, om = (np.broadcast_to(np.asarray(x, float), (n,)) for x in (x0.theta,
                                                                       x0.theta_dot))
        tau = np.zeros(n) if hold else np.broadcast_to(np.asarray(x0.tau, float), (n,))
        return self.enc.encode(LRESET, (*th.tolist(), *om.tolist(), *tau.tolist(), self.case,
                                        self.nonce),
                               (F_HOLD if hold else 0) | (F_TAKEOVER if self.take_over else 0))

    def _check_offer(self, pkt: Packet) -> None:
        if int(pkt.values[1]) != self.n_joints:
            raise JointlabError(f"the joint server at {self._where()} serves "
                                f"{int(pkt.values[1])} joints; this run drives "
                                f"{self.n_joints} ({', '.join(self.joints)})")
        if self.identity is not None:
            self.model_note = check_offer(self.identity, pkt.values[2], pkt.values[3],
                                          pkt.values[4], self._where())

    def _acked(self, pkt: Packet) -> int:
        return int(pkt.values[4 * self.n_joints + 1])

    def _sensor_time(self, pkt: Packet) -> float:
        return float(pkt.values[4 * self.n_joints])

    def _take(self, pkt: Packet) -> JointState:
        n, v = self.n_joints, pkt.values
        arr = np.asarray(v[:4 * n + 1], float)
        th, om, tau, u = (arr[i * n:(i + 1) * n] for i in range(4))
        self.last_seq = pkt.seq
        self.meas_time_s = float(arr[4 * n])
        self.applied_u = u  # type: ignore[assignment]
        self.contact = np.asarray(v[4 * n + 3:], float)
        bad = [f"{q}.{self.joints[i % n] if q != 'plant time' else ''}".rstrip(".")
               for i, q in ((i, _field(i, n)) for i in range(4 * n + 1))
               if not math.isfinite(arr[i])]
        self.meas_fault = f"non-finite {', '.join(bad)} in the limb's measurement" if bad \
            else None
        self.remote_stopped = bool(pkt.flags & F_STOPPED)
        ack_stamp = v[4 * n + 2]
        if ack_stamp:
            self.latency_s = (self._arrival_ns - ack_stamp) * 1e-9
            if len(self._rtt) < 200000:
                self._rtt.append(self.latency_s)
        return JointState(th, om, tau)  # type: ignore[arg-type]

    def write(self, u) -> None:
        u = checked_commands(u, self.n_joints)
        self._last_cmd = u
        self._send(self.enc.encode(LCMD, (*u.tolist(), self.last_seq)))

    def stats(self) -> dict:
        return {**super().stats(), "joints": list(self.joints)}


#: a robot-path row's per-joint fields -> ``simulate_limb``'s column quantity
SIM_QUANTITY = {"theta": "theta_rad", "theta_dot": "theta_dot_rad_s", "tau": "tau_nm",
                "tau_des": "tau_des_nm", "u": "u", "theta_ref": "theta_ref_rad",
                "theta_dot_ref": "theta_dot_ref_rad_s"}


def sim_columns(log: Any, joints: Sequence[str]) -> dict[str, np.ndarray]:
    """The columns ``simulate_limb`` names, from a robot-path log of a limb (``Layout``
    columns ``field.joint`` and the contact sensor's): ``<joint>_theta_rad``, ...,
    ``contact_force_n`` (|F|), ``contact_x_m`` ... ``contact_fz_n`` (the moment columns
    ``contact_m*_nm`` NaN: the sensor's fields carry force and point only); the experiments'
    metrics read these."""
    from jointlab.limbs.loop import CONTACT_COLUMNS

    out: dict[str, np.ndarray] = {}
    for f, q in SIM_QUANTITY.items():
        for j in joints:
            out[f"{j}_{q}"] = np.asarray(log[f"{f}.{j}"], float)
    F = np.array([log[f"contact_f{a}_n"] for a in "xyz"], float)
    force = dict(zip(CONTACT_COLUMNS[:7], [np.linalg.norm(F, axis=0),
                                           *(log[f"contact_{a}_m"] for a in "xyz"), *F],
                     strict=True))
    out.update({k: np.asarray(v, float) for k, v in force.items()})
    # the moment: NaN, the contact sensor's fields carry force and point only
    out.update({k: np.full(F.shape[1], math.nan) for k in CONTACT_COLUMNS[7:]})
    return out


def limb_driver(url: str, case: Any, index: int, key: bytes | None, faults=None,
                take_over: bool = False):
    """The limb driver ``url`` names for experiment case number ``index``."""
    from jointlab.hw.udp import parse_udp_url

    if url in ("inproc://", "inproc"):
        return LimbInProcessDriver(case.plant, case.disturbance, seed=case.seed)
    host, port = parse_udp_url(url)
    return LimbUdpDriver(host, port, case.plant.joints, key, faults,
                         period_s=case.plant.dt, take_over=take_over, case=index,
                         identity=identity_of(case.plant))


def _field(i: int, n: int) -> str:
    return ("theta", "theta_dot", "tau", "applied command", "plant time")[min(i // n, 4)]


class LimbInProcessDriver(InProcessDriver):
    """A limb plant stepped in real time in this process, with its disturbance's joint
    torques every plant period and its joints' sensors (``plant.joint_sensing``, seeded
    with ``seed``: the run's, as ``simulate_limb``'s) applied to every measurement
    (``InProcessDriver`` with (n,) arrays)."""

    def __init__(self, plant: Any, disturbance: Any = None, max_catch_up: int = 1000,
                 seed: int | None = None) -> None:
        # (InProcessDriver's fields; its __init__ reads a single joint's plant)
        self.plant = plant
        self.disturbance = None
        self._sensors = None  # (the single joint's; the limb's are _limb_sensors)
        self._limb_sensors = limb_sensor_stream(plant, seed)
        self.seed = seed
        self.period_s = float(plant.dt)
        self.max_catch_up = int(max_catch_up)
        self._u = plant.safe_command()
        self._stopped = True
        self._t0 = 0.0
        self._steps = 0
        self._meas = None
        self._fresh = False
        self._caught_up = 0
        self.joints = tuple(plant.joints)
        self.n_joints = len(self.joints)
        self.command_name = "per joint"
        self.contact = contact_of(disturbance)
        self._forces = PeriodForces(disturbance, plant, self.period_s)

    def start(self, x0: Start | None = None, timeout_s: float = 1.0) -> float:
        plant: Any = self.plant
        self._meas = plant.reset(*((None, None, None) if x0 is None else
                                   (x0.theta, x0.theta_dot, x0.tau)), seed=self.seed)
        if self._limb_sensors is not None:  # period 0's sample, as simulate_limb's
            self._limb_sensors.start(self._meas)
            self._meas = self._limb_sensors.read(self._meas)
        self.contact = self._forces.start()
        return self._armed()

    def _step_once(self, u, t: float):
        # (t [s] is period self._steps's start, self._steps * period_s: ``PeriodForces``
        # computes it so)
        meas = self.plant.step(u, self._forces.over(self._steps))
        self.contact = self._forces.stepped(self._steps + 1)
        return meas if self._limb_sensors is None else self._limb_sensors.read(meas)

    def write(self, u) -> None:
        self._u = checked_commands(u, self.n_joints)  # type: ignore[assignment]
        self._cmd_new = True


def serve_limb(scenarios: Sequence[Scenario], host: str = "127.0.0.1", port: int = 0,
               key: bytes | None = None, duration_s: float | None = None, out=None,
               watchdog_s: float = 0.02, name: str = "limb", lockstep: bool = False) -> dict:
    """``jointlab serve-sim --robot``: print ``listening udp://HOST:PORT``, serve the limb,
    print the stats as one JSON line at the end."""
    import json
    import sys

    out = sys.stdout if out is None else out
    plant = scenarios[0].plant
    check_range("watchdog_s", watchdog_s, plant.dt, 60.0)
    server = LimbServer(scenarios, host, port, key,
                        watchdog_ticks=max(1, int(round(watchdog_s / plant.dt))),
                        log=sys.stderr, lockstep=lockstep)
    try:
        h, p = server.address
        print(f"listening udp://{h}:{p} robot={name} joints={server.n} "
              f"clock={'lockstep' if lockstep else 'realtime'} "
              f"scenarios={','.join(s.label for s in scenarios)} "
              f"auth={'hmac-sha256' if key else 'none'} protocol={VERSION}", file=out,
              flush=True)
        stats = server.serve(duration_s)
    finally:
        server.close()
    print(json.dumps(stats), file=out, flush=True)
    return stats
