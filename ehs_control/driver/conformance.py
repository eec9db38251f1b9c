"""Conformance suite for actuator-side nodes (pytest): what every pump driver must do.

A driver package runs it against itself by importing the tests into one of its test modules and
saying how to start the driver (in wall-clock mode, with its own parameters)::

    # test/test_conformance.py of my_pump_driver
    import pytest
    from ehs_control.driver.conformance import *  # noqa: F401,F403  (the tests and fixtures)

    @pytest.fixture
    def driver_command():
        return ["ros2", "run", "my_pump_driver", "driver", "--ros-args", "-p", "port:=/dev/ttyX"]

    @pytest.fixture
    def driver_node():      # the node name: services are /<name>/arm and /<name>/disarm
        return "pump_driver"

The suite appends ``--ros-args -p key:=value`` for the settings a test needs (limits,
timeouts). Every test starts the driver afresh on loopback with a domain id of its own, plays
the controller's part (commands at 1 kHz, services, e-stop, a second publisher) and watches
``/ehs/angle`` and ``/ehs/driver/state``. It checks: the topic contract (stamps on the period
grid, on the system clock); starting disarmed; arming; NaN rejection; voltage and slew limits;
safety parameters that cannot be changed at run time; the command watchdog; the e-stop;
commands followed only when they answer the driver's own samples with its session token and
carry a valid message authentication code with a sequence number above the last one
(token-copying, wrongly keyed, unsigned and replayed command streams never act; a stream of
them raises an ERROR diagnostic); signed samples; a key file others can read refused at start;
the second-publisher lock-out; a clean shutdown on SIGINT. The driver gets its key by
``-p auth.key_file:=<file>`` (:func:`auth_key` fixture; docs/security.md). ``ehs_sim``'s plant
passes it (``test/ros/test_driver_conformance.py``).

No test asserts a speed: the suite is for drivers on unknown hardware and machines. The probe is
a Python subscriber on a best-effort stream and sees only part of a 10 kHz stream on a slow
machine, so the contract is checked on what it does see (every stamp on the period grid, the
stamps on the system clock), and reactions (e-stop, watchdog) within :data:`REACTION_BOUND_S`
(150 ms, a safety reviewer's figure; it includes the DDS delivery of the e-stop or the last
command). A slow drive's package raises it with the environment variable
:data:`REACTION_BOUND_ENV` (seconds) or by overriding the ``reaction_bound`` fixture, which
also tightens it. Waits for something that must
happen end as soon as it does; :data:`WAIT_S` only bounds a failure.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pytest

from ehs_control.ros import wire
from ehs_control.ros.auth import REQUEST_OPS, StreamReceiver, create_key, load_key, sender
from ehs_control.ros.contract import (
    DRIVER_STATE_FIELDS,
    DRIVER_STATES,
    FASTDDS_PROFILE,
    JOINT_NAME,
    PUMP_NAME,
    TOPIC_ANGLE,
    TOPIC_COMMAND,
    TOPIC_DRIVER_STATE,
    TOPIC_ESTOP,
    latched_qos,
    node_topic,
    stream_qos,
)
from ehs_control.ros.remote_parameters import RemoteParameters
from ehs_control.ros.requests import RequestClient

__all__ = [
    "DriverProbe",
    "RemoteParameters",
    "auth_key",
    "command_timeout",
    "conformance_env",
    "domain_ids",
    "driver",
    "driver_command",
    "driver_node",
    "driver_period",
    "reaction_bound",
    "reaction_bound_s",
    "test_arming_makes_it_follow_commands",
    "test_arming_needs_a_signed_request",
    "test_e_stop_release_needs_a_signed_request",
    "test_insecure_driver_takes_the_plain_trigger_and_release",
    "test_clean_shutdown_on_sigint",
    "test_commands_must_answer_the_drivers_own_samples",
    "test_e_stop_stops_at_once_and_blocks_arming",
    "test_non_finite_commands_never_reach_the_pump",
    "test_safety_parameters_are_read_only_at_run_time",
    "test_publishes_the_angle_contract",
    "test_refuses_a_key_file_others_can_read",
    "test_unauthenticated_commands_are_counted_and_raise_a_diagnostic",
    "test_second_command_publisher_locks_the_driver_out",
    "test_starts_disarmed_and_moves_nothing",
    "test_voltage_and_slew_limits",
    "test_watchdog_zeroes_a_stale_command",
]


def session_offset(span: int) -> int:
    """0..span-1, the same in every worker of one pytest-xdist session and different (almost
    always) from the last session's: where each worker starts in its slice of domain ids, so
    that the nodes a crashed earlier session left behind do not answer this one's."""
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID", "")
    return int(hashlib.sha256(uid.encode()).hexdigest(), 16) % span if uid else 0


def domain_ids(first: int, last: int, base_offset: int = 0) -> Iterator[int]:
    """ROS_DOMAIN_IDs for consecutive tests, so that concurrent tests never share one: under
    pytest-xdist each worker counts through its own slice of ``first..last``, from a point
    the session draws (:func:`session_offset`); otherwise from ``EHS_TEST_DOMAIN_BASE`` +
    ``base_offset`` when set (sessions sharing a machine give each its range), else from
    ``first`` + this process's id modulo the range, all modulo 230."""
    span = last - first + 1
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if workers > 1:
        size = max(1, span // workers)
        start = first + int(os.environ["PYTEST_XDIST_WORKER"].removeprefix("gw")) * size
        offset = session_offset(size)
        return (start + (offset + n) % size for n in itertools.count())
    base = os.environ.get("EHS_TEST_DOMAIN_BASE")
    start = int(base) + base_offset if base else first + os.getpid() % span
    return (n % 230 for n in itertools.count(start))


_DOMAINS = domain_ids(180, 199, base_offset=15)  # the ros tests' own count starts at the base

#: How late a reaction (e-stop, command watchdog) may be [s], beyond the driver's own timeout:
#: from the probe's e-stop (or its last command) to the first tick the driver stamps with 0 V,
#: so DDS delivery one way included. What a safety reviewer accepts for a pump's stop; not a
#: real-time figure (measure those in a benchmark).
REACTION_BOUND_S = 0.15
#: Environment variable that sets the bound [s] for a slow drive (a number > 0).
REACTION_BOUND_ENV = "EHS_CONFORMANCE_REACTION_BOUND_S"
#: How long to wait for something that must happen before calling it a failure [s].
WAIT_S = 10.0
#: How far the newest sample's stamp may trail the system clock when the probe takes it [s].
STAMP_LAG_BOUND_S = 1.0
ARMED = DRIVER_STATES.index("armed")
U = 5.0  # the test command [V]


# -- fixtures a driver package overrides ---------------------------------------------------
@pytest.fixture
def driver_command() -> list[str]:
    """How to start the driver under test (wall-clock mode). Default: ehs_sim's plant."""
    exe = Path(sys.prefix) / "lib" / "ehs_sim" / "plant"
    return [str(exe), "--ros-args", "-p", "ros.clock_mode:=wall", "-p", "run.duration:=600.0"]


@pytest.fixture
def driver_node() -> str:
    """The driver's node name (its services are /<name>/arm and /<name>/disarm)."""
    return "plant"


@pytest.fixture
def driver_period() -> float:
    """The driver's sample period [s]."""
    return 1e-4


@pytest.fixture
def command_timeout() -> float:
    """The ``safety.command_timeout`` the suite starts the driver with [s]: the deployed
    default (``config/ehs.yaml``). With 0.1 s the probe's own commands, sent from Python at
    1 kHz, came 123 ms apart under two CPU hogs, and the tests that arm failed at random on
    the watchdog doing its job."""
    return 0.25


@pytest.fixture
def reaction_bound() -> float:
    """How late an e-stop or watchdog reaction may be [s]: :data:`REACTION_BOUND_S`, or the
    value of :data:`REACTION_BOUND_ENV`."""
    return reaction_bound_s()


def reaction_bound_s() -> float:
    """:data:`REACTION_BOUND_S`, or :data:`REACTION_BOUND_ENV`'s value (refused unless a finite
    number > 0)."""
    text = os.environ.get(REACTION_BOUND_ENV, "").strip()
    if not text:
        return REACTION_BOUND_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise pytest.UsageError(f"{REACTION_BOUND_ENV}={text!r}: a bound in seconds > 0")
    return value


@pytest.fixture
def conformance_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Loopback-only DDS and a domain id of this test's own."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(next(_DOMAINS)))
    if FASTDDS_PROFILE.exists() and "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ:
        monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))
    paths = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
    if sys.prefix not in paths:
        monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join([*filter(None, paths), sys.prefix]))
    return dict(os.environ)


@pytest.fixture
def auth_key(tmp_path: Path) -> tuple[Path, bytes]:
    """A fresh key file for the driver under test (mode 0600) and its key."""
    path = create_key(tmp_path / "stack.key")
    return path, load_key(path)


class DriverProbe:
    """The controller's side of the contract, for tests: commands (signed with ``key``),
    services, observations. Impostors: :attr:`forge` replaces (stamp, token) of each
    command, :attr:`forge_key` signs with another key (None: unsigned), :attr:`replay` sends
    these captured messages again instead of new ones (:attr:`sent` holds what was sent)."""

    def __init__(self, node_name: str, key: bytes) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64MultiArray
        from std_srvs.srv import Trigger

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"conformance_probe_{os.getpid()}", context=self.context)
        self.driver_name = node_name
        self.pub_cmd = self.node.create_publisher(
            JointState, node_topic(TOPIC_COMMAND), stream_qos()
        )
        self.pub_estop = self.node.create_publisher(Bool, node_topic(TOPIC_ESTOP), latched_qos())
        self.angles: list[tuple[int, float]] = []
        self.angle_taken_ns: list[int] = []  # system clock when each sample was taken
        self.states: list[tuple[float, ...]] = []
        self.lock = threading.Lock()
        self.key = key
        self.angle_receiver = StreamReceiver(JOINT_NAME, "position", key)
        self.signing: tuple[str, bytes | None] = ("", key)  # (token, key) of command_codec
        self.command_codec = sender(PUMP_NAME, "effort", key)
        self.forge_key: bytes | None = key
        self.replay: list[bytes] | None = None
        self.sent: deque[bytes] = deque(maxlen=5000)
        qos = stream_qos()
        self.node.create_subscription(
            JointState, node_topic(TOPIC_ANGLE), self._on_angle, qos, raw=True
        )
        self.node.create_subscription(
            Float64MultiArray,
            node_topic(TOPIC_DRIVER_STATE),
            self._on_state,
            stream_qos(),
            raw=True,
        )
        self.clients = {
            name: self.node.create_client(Trigger, f"/{node_name}/{name}")
            for name in ("arm", "disarm", "reset")
        }
        #: arm, reset and the e-stop release: signed requests (the spinner thread spins)
        self.requests = RequestClient(self.node, key, time.sleep)
        self._Trigger = Trigger
        self._Bool = Bool
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.command: Callable[[], float] | None = None
        self.newest: tuple[int, str] | None = None  # (stamp, token) of the newest sample
        self.forge: Callable[[int, str], tuple[int, str]] | None = None
        self.running = True
        #: what :meth:`in_spinner` hands the spinner thread: (function, its future)
        self.calls: queue.SimpleQueue[tuple[Callable[[], Any], Future[Any]]] = queue.SimpleQueue()
        self.spinner = threading.Thread(target=self._spin, daemon=True)
        self.spinner.start()
        self.sender = threading.Thread(target=self._send, daemon=True)
        self.sender.start()

    def _spin(self) -> None:
        while self.running:
            self.executor.spin_once(timeout_sec=0.01)
            while not self.calls.empty():
                fn, future = self.calls.get_nowait()
                try:
                    future.set_result(fn())
                except Exception as err:  # noqa: BLE001 - handed to the caller
                    future.set_exception(err)

    def in_spinner(self, fn: Callable[[], Any]) -> Any:
        """``fn()`` run on the spinner thread between two spins, its result returned here. An
        endpoint destroyed from another thread while the executor waits on it ends that
        spin with ``InvalidHandle``: under two CPU hogs that killed the spinner, and every
        state the test then waited for never came."""
        future: Future[Any] = Future()
        self.calls.put((fn, future))
        return future.result(timeout=WAIT_S)

    def destroy_publisher(self, pub: Any) -> None:
        """Destroy a publisher of :attr:`node` (:meth:`in_spinner`)."""
        self.in_spinner(lambda: self.node.destroy_publisher(pub))

    def _send(self) -> None:
        """1 kHz: the command answers the newest sample, with the driver's token, signed (as
        the controller does), or what :attr:`forge`, :attr:`forge_key`, :attr:`replay` say."""
        replayed = itertools.count()
        while self.running:
            # one read of each: the test thread switches them while this one runs
            fn, newest, replay, forge = self.command, self.newest, self.replay, self.forge
            if replay:
                self.pub_cmd.publish(replay[next(replayed) % len(replay)])
            elif fn is not None and newest is not None:
                stamp, token = forge(*newest) if forge else newest
                key = self.forge_key if forge else self.key
                if (token, key) != self.signing:
                    self.command_codec = sender(PUMP_NAME, "effort", key, token)
                    self.signing = (token, key)
                data = self.command_codec.encode(stamp, fn())
                self.pub_cmd.publish(data)
                self.sent.append(data)
            time.sleep(0.001)

    def _on_angle(self, data: bytes) -> None:
        try:
            taken = self.angle_receiver.take(data)
        except wire.WireError:
            taken = None
        stamp, y, token = (-1, math.nan, "") if taken is None else taken
        with self.lock:
            self.angles.append((stamp, y))
            self.angle_taken_ns.append(time.time_ns())
        if stamp >= 0:
            self.newest = (stamp, token)

    def _on_state(self, data: bytes) -> None:
        names, values = wire.decode_float64_array(data)
        if names == DRIVER_STATE_FIELDS:
            with self.lock:
                self.states.append(tuple(values.tolist()))

    def send(self, u: float | Callable[[], float] | None) -> None:
        """Publish this command (a value or a function of nothing) at 1 kHz; None = stop."""
        self.command = u if callable(u) or u is None else (lambda: u)

    def call(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        """``arm``, ``reset``: a signed request (as ``ehs arm``); ``disarm``: the Trigger."""
        if service in REQUEST_OPS:
            return self.requests.call(f"/{self.driver_name}", service, timeout)
        return self.trigger(service, timeout)

    def trigger(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        """The plain std_srvs/Trigger ``/<driver>/<service>`` (as ``ros2 service call``)."""
        client = self.clients[service]
        assert client.wait_for_service(timeout_sec=timeout), f"no /{self.driver_name}/{service}"
        future = client.call_async(self._Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        assert future.done(), f"/{self.driver_name}/{service} did not answer"
        return future.result().success, future.result().message

    def estop(self, engaged: bool, signed: bool = True) -> None:
        """Engage (``/ehs/estop`` true); release by a signed request (``signed``), or by an
        unsigned false, which a driver with a key ignores."""
        if engaged or not signed:
            self.pub_estop.publish(self._Bool(data=engaged))
        else:
            ok, message = self.requests.call(f"/{self.driver_name}", "estop_release")
            assert ok, f"the signed e-stop release was refused: {message}"

    def states_since(self, t_s: float) -> list[tuple[float, ...]]:
        """Driver states (t, u_received, u_applied, state) stamped at or after ``t_s``."""
        with self.lock:
            return [s for s in self.states if s[0] >= t_s]

    def wait_for(self, pred: Callable[[tuple[float, ...]], bool], since: float, timeout: float):
        """The first state since ``since`` [s, system clock] satisfying ``pred``, or None.
        Each state is looked at once: rescanning a long run's states every 5 ms would take CPU
        (and the GIL) from the probe's own 1 kHz threads on a loaded machine."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            with self.lock:
                new = self.states[seen:]
            seen += len(new)
            for s in new:
                if s[0] >= since and pred(s):
                    return s
            if time.monotonic() >= deadline:
                return None
            assert self.spinner.is_alive(), "the probe's spinner thread died: no states come"
            time.sleep(0.005)

    def close(self) -> None:
        self.running = False
        self.spinner.join(timeout=2)
        self.sender.join(timeout=2)
        self.requests.close()
        self.node.destroy_node()
        self.context.try_shutdown()


#: What an attacker on the domain sets to remove the actuator side's limits and watchdog.
LIFTED_DRIVER_LIMITS = {
    "safety.voltage_limit": math.inf,
    "safety.slew_limit": math.inf,
    "safety.command_timeout": 1e9,
    "safety.arm_on_start": True,
}


@pytest.fixture
def driver(conformance_env, driver_command, driver_node, command_timeout, tmp_path, auth_key):  # noqa: ANN001, ANN201, PLR0913
    """``driver(**params)`` starts the driver with these parameters (and ``auth.key_file``,
    the :func:`auth_key` file), and a probe; returns (process, probe). The driver's output
    goes to ``tmp_path/driver.log``."""
    procs: list[subprocess.Popen] = []
    probes: list[DriverProbe] = []

    def _launch(**params: Any) -> tuple[subprocess.Popen, DriverProbe]:
        settings = {
            "safety.command_timeout": float(command_timeout),
            "auth.key_file": str(auth_key[0]),
            **params,
        }
        args = [a for k, v in settings.items() for a in ("-p", f"{k}:={_ros(v)}")]
        with (tmp_path / "driver.log").open("a") as log:
            proc = subprocess.Popen(
                [*driver_command, "--ros-args", *args],
                env=conformance_env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        procs.append(proc)
        probe = DriverProbe(driver_node, auth_key[1])
        probes.append(probe)
        assert probe.wait_for(lambda s: True, 0.0, 30.0) is not None, (
            "no /ehs/driver/state from the driver within 30 s"
        )
        return proc, probe

    yield _launch
    for probe in probes:
        probe.close()
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _ros(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return value if isinstance(value, str) else repr(value)


def _now() -> float:
    return time.time_ns() / 1e9


def _applied(states: Sequence[tuple[float, ...]]) -> list[float]:
    return [s[2] for s in states]


# -- the tests ----------------------------------------------------------------------------
def test_publishes_the_angle_contract(driver, driver_period) -> None:  # noqa: ANN001
    """Every sample the probe sees: finite, stamps increasing on the period grid and on the
    system clock (a sample time, not a counter). The probe may miss samples (best effort, a
    Python subscriber): how many arrive is not the driver's rate and is not judged."""
    _, probe = driver()
    time.sleep(2.0)
    with probe.lock:
        samples = list(probe.angles)
        taken = list(probe.angle_taken_ns)
    assert len(samples) > 10, f"only {len(samples)} signed /ehs/angle samples in 2 s"
    refused = probe.angle_receiver.counters
    assert refused == {"unauthenticated": 0, "replayed": 0}, f"samples refused: {refused}"
    stamps = [s for s, _ in samples]
    assert all(math.isfinite(y) for _, y in samples)
    assert all(b > a for a, b in itertools.pairwise(stamps)), "stamps must increase"
    period_ns = round(driver_period * 1e9)
    assert all((b - a) % period_ns == 0 for a, b in itertools.pairwise(stamps)), "off the grid"
    lag = [(t - s) / 1e9 for s, t in zip(stamps, taken, strict=True)]
    assert min(lag) > -0.05, f"a sample stamped {-min(lag):.3f} s in the future"
    assert sorted(lag)[len(lag) // 2] < STAMP_LAG_BOUND_S, (
        f"stamps trail the system clock by {sorted(lag)[len(lag) // 2]:.2f} s (median)"
    )
    seen_s = (taken[-1] - taken[0]) / 1e9
    covered_s = (stamps[-1] - stamps[0]) / 1e9
    assert covered_s > seen_s - 2 * STAMP_LAG_BOUND_S, (
        f"stamps advanced {covered_s:.2f} s in {seen_s:.2f} s of system time"
    )


def test_starts_disarmed_and_moves_nothing(driver) -> None:  # noqa: ANN001
    _, probe = driver()
    t0 = _now()
    probe.send(U)
    time.sleep(0.5)
    states = probe.states_since(t0)
    assert states and all(s[2] == 0.0 and s[3] != ARMED for s in states)


def test_arming_makes_it_follow_commands(driver) -> None:  # noqa: ANN001
    _, probe = driver()
    probe.send(U)
    time.sleep(0.2)
    ok, message = probe.call("arm")
    assert ok, message
    t0 = _now()
    assert probe.wait_for(lambda s: s[2] == U and s[3] == ARMED, t0, WAIT_S), "does not follow"
    ok, _ = probe.call("disarm")
    t1 = _now()
    assert ok and probe.wait_for(lambda s: s[2] == 0.0 and s[3] != ARMED, t1, WAIT_S)


def test_non_finite_commands_never_reach_the_pump(driver) -> None:  # noqa: ANN001
    _, probe = driver()
    probe.send(U)
    assert probe.call("arm")[0]
    t0 = _now()
    assert probe.wait_for(lambda s: s[2] == U, t0, WAIT_S)
    for bad in (math.nan, math.inf, -math.inf):
        t1 = _now()
        probe.send(bad)
        assert probe.wait_for(lambda s: s[3] != ARMED, t1, WAIT_S), f"{bad} did not disarm"
        probe.send(U)
        # arm once the driver has taken a finite command: one writer's samples arrive in
        # order, so no non-finite one is still in flight to disarm it again
        assert probe.wait_for(lambda s: s[1] == U, _now(), WAIT_S), "U never received"
        assert probe.call("arm")[0]
        assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    assert all(math.isfinite(u) for u in _applied(probe.states_since(t0)))


def test_voltage_and_slew_limits(driver, driver_period) -> None:  # noqa: ANN001
    _, probe = driver(**{"safety.voltage_limit": 10.0, "safety.slew_limit": 2000.0})
    probe.send(1e6)
    assert probe.call("arm")[0]
    t0 = _now()
    assert probe.wait_for(lambda s: s[2] == 10.0, t0, WAIT_S), "never reached the limit"
    probe.send(-1e6)
    time.sleep(0.1)
    states = probe.states_since(t0)
    applied = _applied(states)
    assert max(abs(u) for u in applied) <= 10.0
    step = 2000.0 * driver_period * 1.000001
    pairs = itertools.pairwise(states)
    steps = [abs(b[2] - a[2]) / max(round((b[0] - a[0]) / driver_period), 1) for a, b in pairs]
    assert max(steps) <= step, f"slew {max(steps) / driver_period:.0f} V/s > 2000 V/s"


def test_safety_parameters_are_read_only_at_run_time(driver, driver_node) -> None:  # noqa: ANN001
    """Limits and watchdog cannot be lifted by a parameter client: each set is refused with the
    reason, the values read back are unchanged, no parameter event says otherwise, and a
    command far above the limit is still clamped to it."""
    _, probe = driver(**{"safety.voltage_limit": 3.0})
    tamper = RemoteParameters(probe.node, driver_node)
    before = tamper.get(list(LIFTED_DRIVER_LIMITS))
    for name, (ok, reason) in tamper.set(LIFTED_DRIVER_LIMITS).items():
        assert not ok and name in reason, f"{name}: accepted ({reason!r})"
    assert tamper.get(list(LIFTED_DRIVER_LIMITS)) == before
    assert before["safety.voltage_limit"] == 3.0
    probe.send(1e6)
    assert probe.call("arm")[0]
    t0 = _now()
    assert probe.wait_for(lambda s: s[2] == 3.0, t0, WAIT_S), "the limit is not in force"
    time.sleep(0.2)
    assert max(abs(u) for u in _applied(probe.states_since(t0))) <= 3.0
    assert not tamper.changed, f"parameter events: {tamper.changed} changed"


def test_watchdog_zeroes_a_stale_command(driver, command_timeout, reaction_bound) -> None:  # noqa: ANN001
    _, probe = driver()
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    probe.send(None)
    t_stop = _now()
    zero = probe.wait_for(lambda s: s[2] == 0.0, t_stop, command_timeout + WAIT_S)
    assert zero is not None, "the pump kept the stale command"
    reaction = zero[0] - t_stop
    assert reaction <= command_timeout + reaction_bound, f"reacted after {reaction * 1e3:.0f} ms"
    probe.send(U)  # commands again: no motion until re-armed
    t1 = _now()
    time.sleep(0.3)
    assert all(u == 0.0 for u in _applied(probe.states_since(t1)))
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_e_stop_stops_at_once_and_blocks_arming(driver, reaction_bound) -> None:  # noqa: ANN001
    _, probe = driver()
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    t0 = _now()
    probe.estop(True)
    zero = probe.wait_for(lambda s: s[2] == 0.0, t0, WAIT_S)
    assert zero is not None, "the e-stop did not stop the pump"
    assert zero[0] - t0 < reaction_bound, f"e-stop seen after {(zero[0] - t0) * 1e3:.0f} ms"
    ok, message = probe.call("arm")
    assert not ok and "e-stop" in message
    probe.estop(False)
    time.sleep(0.2)
    t1 = _now()
    time.sleep(0.1)
    assert all(u == 0.0 for u in _applied(probe.states_since(t1)))  # released is not armed
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_commands_must_answer_the_drivers_own_samples(driver) -> None:  # noqa: ANN001
    """One publisher per stream from the first message: a command without the driver's
    session token (the angle's frame_id), answering no sample it published, without a valid
    code (the token copied, but wrongly keyed or unsigned), or a replay of the controller's
    own captured commands (their sequence numbers are used up), never acts. A stream of such
    commands is no command at all: the watchdog disarms."""
    _, probe = driver()
    wrong_key = bytes(32)
    forgeries = (
        (lambda stamp, token: (stamp, "ehs-impostor"), probe.key),  # another session token
        (lambda stamp, token: (time.time_ns(), token), probe.key),  # a stamp it never published
        (lambda stamp, token: (stamp + 10**9, token), probe.key),  # a sample from the future
        (lambda stamp, token: (stamp, token), wrong_key),  # the token copied, another key
        (lambda stamp, token: (stamp, token), None),  # the token copied, unsigned
        (None, "replay"),  # the controller's own commands, captured and sent again
    )
    for i, (forge, key) in enumerate(forgeries):
        probe.forge, probe.command = None, (lambda: 2 * U)
        time.sleep(0.3)  # disarmed: 2U commands are sent (and captured), none applied
        captured = list(probe.sent)[-250:]
        probe.command = lambda: U
        assert probe.call("arm")[0]
        assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S), f"does not follow ({i})"
        t0 = _now()
        if key == "replay":
            probe.replay = captured
        else:
            probe.forge_key = key  # before the forge: a forged command is never signed right
            probe.forge, probe.command = forge, (lambda: 2 * U)
        assert probe.wait_for(lambda s: s[3] != ARMED, t0, WAIT_S), "forgeries kept it armed"
        applied = _applied(probe.states_since(t0))
        assert applied and 2 * U not in applied, "a forged command reached the pump"
        probe.replay = None
    probe.forge, probe.command = None, (lambda: U)  # the real controller's are followed again
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_unauthenticated_commands_are_counted_and_raise_a_diagnostic(driver) -> None:  # noqa: ANN001
    """A stream of commands with the token copied but no valid code: ignored, counted, and an
    ERROR status on /diagnostics says so."""
    from diagnostic_msgs.msg import DiagnosticArray

    _, probe = driver()
    seen: list[Any] = []
    probe.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: seen.extend(m.status), 10
    )
    probe.forge_key = bytes(32)
    probe.forge = lambda stamp, token: (stamp, token)
    probe.send(2 * U)
    deadline = time.monotonic() + WAIT_S

    def alarm() -> Any:
        for st in list(seen):
            if st.level == b"\x02" and "unauthenticated" in st.message:
                return st
        return None

    while alarm() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    status = alarm()
    assert status is not None, "no ERROR diagnostic for a stream of unauthenticated commands"
    values = {kv.key: kv.value for kv in status.values}
    assert int(values.get("unauthenticated_commands", "0")) > 0, values
    assert all(s[2] == 0.0 for s in probe.states_since(0.0))


def test_refuses_a_key_file_others_can_read(  # noqa: PLR0913
    conformance_env,
    driver_command,
    auth_key,
    tmp_path,  # noqa: ANN001
) -> None:
    """A key file with group/other permission bits: the driver refuses to start, naming it."""
    path = auth_key[0]
    path.chmod(0o640)
    proc = subprocess.run(
        [*driver_command, "--ros-args", "-p", f"auth.key_file:={path}"],
        env=conformance_env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out[-2000:]
    assert str(path) in out and "Traceback" not in out, out[-2000:]


def _watch_diagnostics(probe: DriverProbe) -> list[Any]:
    """Every /diagnostics status the probe receives from now on (appended as they come)."""
    from diagnostic_msgs.msg import DiagnosticArray

    seen: list[Any] = []
    probe.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda m: seen.extend(m.status), 10
    )
    return seen


def _driver_values(seen: list[Any], pred: Callable[[dict[str, str], Any], bool]) -> Any:
    """The first status in ``seen`` (:func:`_watch_diagnostics`) with the request counters
    whose values (and status) satisfy ``pred`` within :data:`WAIT_S`, or None."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        for st in list(seen):
            values = {kv.key: kv.value for kv in st.values}
            if "unsigned_triggers" in values and pred(values, st):
                return st
        time.sleep(0.05)
    return None


def _last_values(seen: list[Any]) -> dict[str, str]:
    """The request counters of the newest status in ``seen`` (for a failure's message)."""
    for st in reversed(list(seen)):
        values = {kv.key: kv.value for kv in st.values}
        if "unsigned_triggers" in values:
            return {k: v for k, v in values.items() if "request" in k or "unsigned" in k}
    return {}


def _publish_request(probe: DriverProbe, texts: Sequence[str]) -> None:
    """Publish raw request texts on the driver's ``~/request`` (as a rogue node would)."""
    from rclpy.duration import Duration
    from std_msgs.msg import String

    from ehs_control.ros.requests import request_qos

    pub = probe.node.create_publisher(String, f"/{probe.driver_name}/request", request_qos())
    try:
        deadline = time.monotonic() + WAIT_S
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        # paced: the driver takes them with its services (every 50 ms), a depth-10 queue in
        # between, so a driver loop that stalls up to 0.3 s on a loaded machine loses none;
        # still more than ALARM_COUNT a second, a stream
        for text in texts:
            pub.publish(String(data=text))
            time.sleep(0.03)
        # delivered before the publisher goes (a loaded machine lost the last one unacked)
        pub.wait_for_all_acked(Duration(nanoseconds=int(WAIT_S * 1e9)))
        time.sleep(0.5)  # and taken: the driver's next service poll
    finally:
        probe.destroy_publisher(pub)


def test_arming_needs_a_signed_request(driver) -> None:  # noqa: ANN001
    """With a key, the plain Trigger ``~/arm`` and ``~/reset`` (``ros2 service call``) are
    refused and the pump stays at 0 V; a request signed with another key, a replayed one and
    a stale one are refused and counted, and a stream of them raises an ERROR diagnostic; a
    request signed with the stack's key arms."""
    from ehs_control.ros.auth import RequestSigner

    _, probe = driver()
    seen = _watch_diagnostics(probe)
    probe.send(U)
    t0 = _now()
    for op in ("arm", "reset"):
        ok, message = probe.trigger(op)
        assert not ok and "authenticated request" in message, message
    target = f"/{probe.driver_name}/request"
    rogue = RequestSigner(bytes(32), target)  # the layout right, another key
    good = RequestSigner(probe.key, target)
    stale = good.request("arm", stamp_ns=time.time_ns() - 60 * 10**9)[1]
    _publish_request(probe, [rogue.request("arm")[1] for _ in range(30)] + [stale])
    assert all(u == 0.0 for u in _applied(probe.states_since(t0))), "a refused request armed"
    captured = good.request("arm")[1]
    _publish_request(probe, [captured])  # the real operator's arm: it arms
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S), "a signed request did not arm"
    assert probe.trigger("disarm")[0]
    t1 = _now()
    _publish_request(probe, [captured] * 5)  # replayed
    time.sleep(0.3)
    assert all(u == 0.0 for u in _applied(probe.states_since(t1))), "a replayed request armed"
    # 20 of the 30 rogue ones: a driver stalled > 0.3 s (two CPU hogs) lost one from its
    # depth-10 request queue before taking it; DDS dropped it, not the count
    st = _driver_values(
        seen,
        lambda v, st: (
            int(v["unauthenticated_requests"]) >= 20
            and int(v["replayed_requests"]) >= 5
            and int(v["stale_requests"]) >= 1
            and int(v["unsigned_triggers"]) >= 2
        ),
    )
    assert st is not None, f"the refused requests were not counted: {_last_values(seen)}"
    alarm = _driver_values(seen, lambda v, st: st.level == b"\x02" and "requests" in st.message)
    assert alarm is not None, "a stream of refused requests raised no ERROR diagnostic"
    ok, message = probe.call("arm")
    assert ok, message
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_e_stop_release_needs_a_signed_request(driver) -> None:  # noqa: ANN001
    """An unsigned e-stop engage (anyone may stop) stops; an unsigned release is ignored and
    counted (arming stays refused); the signed release lets it be armed again."""
    _, probe = driver()
    seen = _watch_diagnostics(probe)
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    t0 = _now()
    probe.estop(True)
    assert probe.wait_for(lambda s: s[2] == 0.0, t0, WAIT_S), "the e-stop did not stop the pump"
    probe.estop(False, signed=False)
    time.sleep(0.3)
    ok, message = probe.call("arm")
    assert not ok, f"armed after an unsigned e-stop release: {message}"
    st = _driver_values(seen, lambda v, st: int(v["unsigned_estop_releases"]) >= 1)
    assert st is not None, "the unsigned release was not counted"
    probe.estop(False)
    ok, message = probe.call("arm")
    assert ok, message
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_insecure_driver_takes_the_plain_trigger_and_release(driver) -> None:  # noqa: ANN001
    """``auth.insecure``: the old behaviour, the plain Trigger arms and an unsigned false
    releases the e-stop."""
    _, probe = driver(**{"auth.insecure": True})
    ok, message = probe.trigger("arm")
    assert ok, message
    assert probe.wait_for(lambda s: s[3] == ARMED, _now(), WAIT_S)
    probe.estop(True)
    assert probe.wait_for(lambda s: s[3] != ARMED, _now(), WAIT_S)
    assert not probe.trigger("arm")[0]
    probe.estop(False, signed=False)
    time.sleep(0.3)
    ok, message = probe.trigger("arm")
    assert ok, message


def test_second_command_publisher_locks_the_driver_out(driver) -> None:  # noqa: ANN001
    from sensor_msgs.msg import JointState

    _, probe = driver()
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    t0 = _now()
    intruder = probe.node.create_publisher(JointState, node_topic(TOPIC_COMMAND), stream_qos())
    blocked = DRIVER_STATES.index("blocked")
    hit = probe.wait_for(lambda s: s[2] == 0.0 and s[3] == blocked, t0, WAIT_S)
    assert hit is not None, "a second publisher went unnoticed"
    # ``intruder`` shares the probe's node: the driver counts publishers, not nodes
    ok, message = probe.call("arm")
    assert not ok and "publishers" in message
    probe.destroy_publisher(intruder)
    assert probe.wait_for(lambda s: s[3] == DRIVER_STATES.index("disarmed"), _now(), WAIT_S)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)


def test_clean_shutdown_on_sigint(driver, tmp_path) -> None:  # noqa: ANN001
    proc, probe = driver()
    probe.send(U)
    assert probe.call("arm")[0]
    assert probe.wait_for(lambda s: s[2] == U, _now(), WAIT_S)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=10)
    out = (tmp_path / "driver.log").read_text()
    assert proc.returncode == 0, out[-2000:]
    assert "Traceback" not in out
