"""The controller node with its driver in-process (``-p driver:=<plugin>``): the node shell.

``ros2 run ehs_control ofnbsmc --ros-args -p driver:=sim`` is a complete 10 kHz loop in one
process: the driver plugin (:mod:`ehs_control.driver.interface`) and the law run in the
real-time thread (:class:`ehs_control.executive.loop.Executive`); this shell keeps everything
else out of it:

- the main thread spins ROS: the reference spec (``/ehs/reference/spec``, latched), the e-stop
  (``/ehs/estop``: true from anyone stops; an unsigned false is ignored while a key is in
  use), the signed operator requests (``~/request``: arm, reset, e-stop release, answered on
  ``~/request_answer``; :mod:`ehs_control.ros.requests`, keyed by ``controller.auth.*``),
  ``~/disarm`` and the plain ``~/arm``, ``~/reset`` (std_srvs/Trigger; the last two refused
  unless ``auth.insecure``), 1 Hz ``/diagnostics``; requests reach the loop through its queue;
- a streamer *process* (:mod:`ehs_control.executive.streamer`) takes the loop's rows from
  the ring in shared memory and (a) writes every tick to ``executive.mcap`` (the topics, types
  and layout of a topic-stack log: ``ehs report``, ``rerun`` and ``replay`` read it unchanged),
  (b) publishes the per-tick topics every ``executive.publish_every`` ticks (``/ehs/angle``,
  ``/ehs/pump_voltage``, ``/ehs/controller/state``, ``/ehs/driver/state``, ``/ehs/sim/truth``).
  In its own process it cannot hold the loop's GIL.

The log is complete by construction: in lockstep the loop waits for room in the ring; in wall
mode a full ring drops rows and counts them (``ring_overflows``), it never blocks the loop.
Real-time settings (``executive.rt_priority``, ``cpu``, ``lock_memory``) are applied when the
system permits and reported in diagnostics when refused.
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import secrets
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_control.core.errors import ConfigError, EhsError
from ehs_control.core.laws import N_TRUTH, Controller
from ehs_control.core.params import sections_to_text
from ehs_control.core.reference import SourceLock, TickSampler, spec_from_text
from ehs_control.core.safety import MAX_CATCH_UP
from ehs_control.driver.interface import ActuatorDriver, driver_class
from ehs_control.executive.loop import ROW_FIELDS, Executive
from ehs_control.executive.ring import TickRing
from ehs_control.ros import wire
from ehs_control.ros.auth import node_key
from ehs_control.ros.contract import (
    JOINT_NAME,
    TOPIC_CONTROLLER_CONFIG,
    TOPIC_DIAGNOSTICS,
    TOPIC_DRIVER_ARMED,
    TOPIC_ESTOP,
    TOPIC_REFERENCE_SPEC,
    TOPIC_SIM_CONFIG,
    estop_qos,
    latched_qos,
    node_topic,
)
from ehs_control.ros.diagnostics import Throttle, diagnostic_array
from ehs_control.ros.loop import WaitLoop
from ehs_control.ros.requests import RequestServer
from ehs_control.ros.robot import RobotModel, joint_state_every
from ehs_control.ros.trajectory_planner import (
    LEAD_TICKS,
    MAX_TRIES,
    PlanRequest,
    PlanResult,
    TrajectoryPlanner,
    next_lead,
    start_tick,
    table_buffer,
)

__all__ = ["InProcessNode", "apply_realtime"]


def apply_realtime(priority: int, cpu: int, lock_memory: bool) -> dict[str, str]:
    """SCHED_FIFO, CPU affinity and mlockall for the calling thread/process, as permitted;
    returns what was applied or why not (for diagnostics)."""
    out: dict[str, str] = {}
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            out["rt_priority"] = f"SCHED_FIFO {priority}"
        except (OSError, AttributeError) as err:
            out["rt_priority"] = f"refused: {err}"
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            out["cpu"] = str(cpu)
        except (OSError, ValueError) as err:
            out["cpu"] = f"refused: {err}"
    if lock_memory:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE
            out["lock_memory"] = "mlockall"
        else:
            out["lock_memory"] = f"refused: {os.strerror(ctypes.get_errno())}"
    return out


#: while it waits for its reference, the node says so this often [s]
REFERENCE_NOTE_S = 5.0


class _Table:
    """A reference table in shared memory (the planner's worker fills it), kept mapped while
    the loop may read it."""

    def __init__(self, rows: int) -> None:
        self.shm, self.array = table_buffer(rows)

    def release(self) -> bool:
        """Unmap it; False while a view of it is still alive (try again later)."""
        array, self.array = self.array, None
        del array
        try:
            self.shm.close()
        except BufferError:
            return False
        return True


class InProcessNode:
    """The controller node hosting a driver plugin; see the module docstring."""

    def __init__(self, node: Any, sections: dict[str, dict[str, Any]], driver_name: str) -> None:
        self.node = node
        self.log = node.get_logger()
        self.cfg = cfg = sections["controller"]
        self.sections = sections
        self.mode = cfg["ros.clock_mode"]
        self.law_name = cfg["law"]
        cls = self._open_driver(driver_name)
        self.token = f"ehs-{secrets.token_hex(6)}"
        self.ring = TickRing(ROW_FIELDS, int(cfg["executive.ring_size"]), shared=True)
        self.executive: Executive | None = None
        self.rt_report: dict[str, str] = {}
        self._subscribe_reference_inputs()
        self._subscribe_estop()
        self._create_services()
        self._publish_status_and_settings(cls)
        self.stream_proc: Any = None
        self.stream_conn: Any = None
        self.stream_result: dict[str, Any] = {}
        self.rt_done = threading.Event()
        self.rt_thread: threading.Thread | None = None
        self.log.info(
            f"law {self.law_name} with driver {driver_name!r} in this process, "
            f"{1 / float(cfg['period']):.0f} Hz, clock mode {self.mode}; waiting for the reference"
        )

    def _open_driver(self, driver_name: str) -> type[ActuatorDriver]:
        """Build and open the driver plugin ``driver_name`` (its period must be the
        controller's); returns its class."""
        cls = driver_class(driver_name)
        if self.mode == "sim" and not cls.lockstep_capable:
            raise ConfigError(f"driver {driver_name!r} cannot run in lockstep (ros.clock_mode)")
        self.driver_name = driver_name
        self.driver = cls(self.sections)
        period = float(self.cfg["period"])
        if abs(self.driver.period - period) > 1e-12:
            raise ConfigError(
                f"{cls.section}.period = {self.driver.period:g} s must equal controller.period"
                f" = {period:g} s with the driver in the controller's process"
            )
        self.driver.lockstep = self.mode == "sim"
        self.driver.open()
        return cls

    def _subscribe_reference_inputs(self) -> None:
        """The wait loop, with the reference spec and ~/joint_trajectory (planned in a worker
        process, handed to the loop as tables)."""
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        node = self.node
        self.spec = None
        self.spec_text = ""
        self.reference_lock = SourceLock()
        self.spec_note = Throttle()
        self.loop = WaitLoop(node)
        self.loop.install_signal_handlers()
        self.spec_sub = node.create_subscription(
            String, node_topic(TOPIC_REFERENCE_SPEC), _noop, latched_qos()
        )
        self.loop.add(self.spec_sub, self.on_spec)
        self.loop.add(
            node.create_subscription(JointTrajectory, "~/joint_trajectory", _noop, 10, raw=True),
            self.on_joint_trajectory,
        )
        self.planner = TrajectoryPlanner(int(self.cfg["ros.max_trajectory_points"]), JOINT_NAME)
        self.plan_seq = 0
        #: seq -> (the reference table it is planned from, its own table) being planned
        self.plans: dict[int, tuple[np.ndarray, _Table]] = {}
        self.tables: list[_Table] = []  # handed to the loop (released once out of use)
        self.replans: deque[tuple[PlanRequest, int]] = deque()  # refused by the loop: (it, lead)
        self.refused_note = Throttle()
        self.design_speed = 0.0

    def _subscribe_estop(self) -> None:
        from std_msgs.msg import Bool

        for qos_estop in estop_qos():
            self.loop.add(
                self.node.create_subscription(Bool, node_topic(TOPIC_ESTOP), _noop, qos_estop),
                self.on_estop,
            )
        self.estop = False

    def _create_services(self) -> None:
        """~/arm, ~/disarm, ~/reset; arming, reset and the e-stop's release also as signed
        requests (docs/security.md). The streamer's read-outs stay unsigned (no node acts on
        them)."""
        from std_srvs.srv import Trigger

        for name in ("arm", "disarm", "reset"):
            self.node.create_service(Trigger, f"~/{name}", self._service(name))
        key, key_source = node_key(self.cfg)
        (self.log.warning if key is None else self.log.info)(f"auth: requests: {key_source}")
        handlers = {"arm": self._act_for("arm"), "reset": self._act_for("reset")}
        handlers["estop_release"] = self.release_estop
        self.requests = RequestServer(self.node, self.loop, key, handlers)

    def _publish_status_and_settings(self, cls: type[ActuatorDriver]) -> None:
        """/diagnostics, the armed state (latched, false), and the settings in force, latched:
        the controller's, and a simulator's (its settings describe the run too)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Bool, String

        node = self.node
        self.pub_diag = node.create_publisher(DiagnosticArray, node_topic(TOPIC_DIAGNOSTICS), 10)
        self.pub_armed = node.create_publisher(Bool, node_topic(TOPIC_DRIVER_ARMED), latched_qos())
        self.pub_armed.publish(Bool(data=False))
        self._Bool = Bool
        self.armed_said = False
        self.controller_text = sections_to_text({"controller": self.cfg})
        self.pub_config = node.create_publisher(
            String, node_topic(TOPIC_CONTROLLER_CONFIG), latched_qos()
        )
        self.pub_config.publish(String(data=self.controller_text))
        driver_sections = {cls.section: self.sections[cls.section]}
        driver_sections.update({s: self.sections[s] for s in cls.extra_sections})
        self.sim_text = sections_to_text(driver_sections)
        self.simulated = self.driver.simulator
        if self.simulated:
            self.pub_sim = node.create_publisher(
                String, node_topic(TOPIC_SIM_CONFIG), latched_qos()
            )
            self.pub_sim.publish(String(data=self.sim_text))

    # -- inputs (main thread) ---------------------------------------------------------------
    def on_spec(self, msg: Any) -> None:
        if msg.data == self.spec_text:
            return
        try:
            spec = spec_from_text(msg.data)
        except EhsError as err:
            self.log.error(f"rejected reference spec: {err}")
            return
        if not self.reference_lock.accept(spec.source) or self.spec is not None:
            if self.spec_note():
                why = (
                    f"from a second publisher (source {spec.source or '(none)'})"
                    if spec.source != self.reference_lock.source
                    else "while running (restart the node to follow another)"
                )
                self.log.warning(f"ignored a reference spec {why}")
            return
        self.spec, self.spec_text = spec, msg.data

    def on_joint_trajectory(self, data: bytes) -> None:
        """A serialized ``trajectory_msgs/JointTrajectory`` (as the topic controller takes one,
        with the same checks and the same cap, :mod:`ehs_control.ros.trajectory_planner`):
        the worker process computes the new reference table from the tick the trajectory
        starts at (its stamp; 0 = ``LEAD_TICKS`` ticks, plus a lockstep block, from now) on,
        :meth:`take_plans` hands it to the loop, which swaps it in at that tick."""
        ex = self.executive
        why = self.planner.admit(data)
        if not why and (ex is None or ex.reference_table is None):
            why = (
                "the loop has no reference table (not running yet, or a run longer than the "
                "table holds)"
            )
        if why:
            self.refuse_trajectory(why)
            return
        self.plan_trajectory(data, LEAD_TICKS, 1)

    def plan_trajectory(self, data: bytes, lead: int, tries: int) -> None:
        """Hand ``data`` to the planner: a table to take over at least ``lead`` ticks (and a
        lockstep block, which runs unseen) after the loop's tick."""
        ex = self.executive
        table = ex.reference_table
        rows = table.shape[0]
        stamp = wire.header_stamp(data) or 0
        first = start_tick(stamp, ex.epoch_ns, ex.h_ns, ex.k + ex.block_ticks, lead)
        if first >= rows:
            self.refuse_trajectory(f"it starts at tick {first}, after the run's end")
            return
        self.plan_seq += 1
        new = _Table(rows)
        self.plans[self.plan_seq] = (table, new)
        y, v, a = (float(x) for x in table[first, :3])
        self.planner.submit(
            PlanRequest(
                self.plan_seq, data, JOINT_NAME, first, (y, v, a),
                float(self.cfg["safety.angle_limit"]), self.design_speed, ex.period,
                table=(new.shm.name, rows), tries=tries,
                planned_at=ex.k, tag=(ex.counters["trajectories_followed"], lead),
            )
        )  # fmt: skip

    def refuse_trajectory(self, why: str) -> None:
        """Count a refused joint trajectory; log the reason at most once a second."""
        ex = self.executive
        n = 0
        if ex is not None:
            ex.counters["refused_trajectories"] += 1
            n = ex.counters["refused_trajectories"]
        if self.refused_note():
            self.log.error(f"refused a joint trajectory ({n} so far): {why}; the current "
                           "reference stays")  # fmt: skip

    def take_plans(self) -> None:
        """Main thread: hand a finished plan to the loop (or plan it again further ahead if
        the loop passed its start, or the reference it starts from changed meanwhile)."""
        while self.replans:
            req, lead = self.replans.popleft()
            self.plan_again(req, lead, "the loop refused it")
        result = self.planner.poll()
        if result is None:
            self.release_tables()
            return
        req = result.request
        for seq in [s for s in self.plans if s < req.seq]:  # superseded: never planned
            self.plans.pop(seq)[1].release()
        basis, new = self.plans.pop(req.seq)
        new.shm.unlink()  # mapped here until released; the name is not needed any more
        generation, lead = req.tag
        ex = self.executive
        if req.seq != self.plan_seq or result.error:
            new.release()
            if result.error:
                self.refuse_trajectory(result.error)
            return
        late = req.first < ex.k + ex.block_ticks
        if late or generation != ex.counters["trajectories_followed"]:
            new.release()
            lead = next_lead(lead, req.planned_at, ex.k) if late else lead
            self.plan_again(req, lead, f"tick {req.first} passed")
            return
        lo = max(req.first - MAX_CATCH_UP, 0)  # a late tick at the start catches up over them
        new.array[lo : req.first] = basis[lo : req.first]
        self.tables.append(new)
        ex.request(("reference", req.first, new.array, generation), self._handed(result))

    def plan_again(self, req: PlanRequest, lead: int, why: str) -> None:
        if req.tries >= MAX_TRIES:
            self.refuse_trajectory(f"not planned before its start in {req.tries} tries ({why})")
        else:
            self.plan_trajectory(req.data, lead, req.tries + 1)

    def _handed(self, result: PlanResult) -> Any:
        """The loop's answer to a handed plan (called on the loop's thread)."""

        def done(answer: Any) -> None:
            ok, text = answer
            if ok:
                self.log.info(f"following the joint trajectory {text}: {result.describe}")
            else:  # planned again by the main thread
                req = result.request
                self.replans.append((req, next_lead(req.tag[1], req.planned_at, self.executive.k)))

        return done

    def release_tables(self) -> None:
        """Unmap the handed tables the loop no longer reads (the newest may be queued)."""
        ex = self.executive
        pending = ex.pending_table  # read before the table in force (the loop's order)
        in_use = {id(ex.reference_table), id(pending[1]) if pending else 0}
        keep = [t for t in self.tables[:-1] if id(t.array) in in_use or not t.release()]
        self.tables = [*keep, *self.tables[-1:]]

    def on_estop(self, msg: Any) -> None:
        """``/ehs/estop``: true engages from anyone; an unsigned false releases only with
        ``auth.insecure`` (else ignored, counted: :meth:`release_estop` is the signed one)."""
        engaged = bool(msg.data)
        if not engaged and self.estop and not self.requests.plain_release_allowed():
            return
        self.set_estop(engaged)

    def set_estop(self, engaged: bool) -> None:
        self.estop = engaged
        if self.executive is not None:
            self.executive.request("estop_on" if engaged else "estop_off")

    def release_estop(self) -> tuple[bool, str]:
        """The signed ``estop_release``: the e-stop off (the loop disarmed; arm again)."""
        if not self.estop:
            return True, "no e-stop engaged"
        self.set_estop(False)
        return True, "e-stop released (disarmed: arm to follow commands)"

    def _service(self, what: str) -> Any:
        """The Trigger ``~/<what>``; ``arm`` and ``reset`` refused while a key is in use."""
        act = self._act_for(what)

        def handler(request: Any, response: Any) -> Any:
            del request
            refused = self.requests.plain_trigger(what) if what != "disarm" else None
            response.success, response.message = refused or act()
            return response

        return handler

    def _act_for(self, what: str) -> Any:
        """``what`` (arm, disarm, reset) through the loop's queue: () -> (success, message)."""

        def act() -> tuple[bool, str]:
            ex = self.executive
            if ex is None:
                return False, "not running yet (no reference)"
            done = threading.Event()
            box: list[Any] = []
            ex.request(what, lambda result: (box.append(result), done.set()))
            if not done.wait(2.0):
                return False, "the loop did not answer in 2 s"
            result = box[0]
            if what == "reset":
                fault, driver_note = result
                message = "no fault" if fault is None else f"cleared {fault.code}"
                ok, message = True, message + (f"; driver: {driver_note}" if driver_note else "")
            else:
                ok, message = bool(result[0]), str(result[1])
            self.log.info(f"{what}: {message}")
            return ok, message

        return act

    # -- the run ----------------------------------------------------------------------------
    def start(self) -> None:
        """Build the loop for the reference and start its thread."""
        spec, cfg = self.spec, self.cfg
        self.design_speed = spec.trajectory.peak_speed()
        controller = Controller(cfg, self.design_speed)
        controller.warm_up()  # load the compiled law now, not in tick 0
        # the sampler's offset is set once the wall-clock epoch is known (Executive.run_wall)
        sampler = TickSampler(spec.trajectory, float(cfg["period"]), spec.start_ns / 1e9)
        self.executive = ex = Executive(
            self.driver, cfg, self.sections[self.driver.section], sampler, controller, self.ring
        )
        ex.epoch_hook = lambda epoch: setattr(sampler, "offset", (spec.start_ns - epoch) / 1e9)
        ex.start_ns = spec.start_ns if self.mode == "wall" else 0  # begin with the reference
        if self.estop:
            ex.request("estop_on")
        self.start_streamer()
        self.rt_thread = threading.Thread(target=self._rt_main, name="ehs-rt", daemon=True)
        self.rt_thread.start()

    def _rt_main(self) -> None:
        cfg, ex = self.cfg, self.executive
        self.rt_report = apply_realtime(
            int(cfg["executive.rt_priority"]), int(cfg["executive.cpu"]),
            bool(cfg["executive.lock_memory"]),
        )  # fmt: skip
        for key, text in self.rt_report.items():
            (self.log.warning if text.startswith("refused") else self.log.info)(f"{key}: {text}")
        previous = sys.getswitchinterval()
        sys.setswitchinterval(float(cfg["executive.switch_interval"]))
        gc_was = gc.isenabled()
        gc.disable()  # no collector pause inside a period (reference counting still frees)
        try:
            ex.run(self.driver.n_ticks, self.miss_schedule())
            if ex.stopped_early:
                self.log.error(f"the loop stopped: {ex.stopped_early}")
        finally:
            if gc_was:
                gc.enable()
            sys.setswitchinterval(previous)
            self.ring.finish()
            self.rt_done.set()

    def miss_schedule(self) -> np.ndarray | None:
        """Lockstep with a simulator: ``run.miss_*``'s injected misses, as the offline engine."""
        run = self.sections.get("run")
        if self.mode != "sim" or not run or not run.get("miss_rate") or not self.driver.n_ticks:
            return None
        from ehs_control.core.misses import miss_schedule

        n = self.driver.n_ticks
        return miss_schedule(n, run["miss_rate"], run["miss_burst"], run["miss_seed"])

    def start_streamer(self) -> None:
        """The streamer process (:mod:`ehs_control.executive.streamer`) on the shared ring."""
        import multiprocessing

        from ehs_control.executive.streamer import StreamPlan, stream_main

        cfg = self.cfg
        plant = self.sections.get("plant", {})
        plan = StreamPlan(
            ring_name=self.ring.name,
            fields=self.ring.fields,
            capacity=self.ring.capacity,
            mcap=str(cfg["executive.mcap"]),
            publish_every=int(cfg["executive.publish_every"]),
            frame_id=self.token,
            clock_every=int(plant.get("ros.clock_every", 0)) if self.mode == "sim" else 0,
            mode=self.mode,
            source=f"in-process executive ({self.driver_name})",
            spec_text=self.spec_text,
            controller_text=self.controller_text,
            sim_text=self.sim_text if self.simulated else "",
            truth=self.driver.truth(0, np.full(N_TRUTH, np.nan)),
            avoid_cpu=int(cfg["executive.cpu"]),
            namespace=self.node.get_namespace(),
            robot_text=RobotModel.from_controller(cfg).urdf(float(cfg["safety.max_rate"])),
            joint_every=joint_state_every(float(cfg["period"])),
        )
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no rclpy state copied
        self.stream_conn, child = ctx.Pipe()
        self.stream_proc = ctx.Process(
            target=stream_main, args=(plan, child), name="ehs-streamer", daemon=True
        )
        self.stream_proc.start()
        if not self.stream_conn.poll(60.0) or self.stream_conn.recv() != "ready":
            raise EhsError("the streamer process did not start within 60 s")

    def run(self) -> None:
        note = time.monotonic() + REFERENCE_NOTE_S
        while self.spec is None:
            if self.loop.stop_requested:
                return
            self.loop.spin_once(0.05)
            if time.monotonic() >= note:
                note += REFERENCE_NOTE_S
                self.log.info(
                    f"still no reference on {self.spec_sub.topic_name}: the loop starts when "
                    "the trajectory node publishes one (ros2 run ehs_control trajectory, with "
                    "the same ros.clock_mode)"
                )
        self.start()
        next_diag = time.monotonic() + 1.0
        while self.rt_thread.is_alive():
            if self.loop.stop_requested:
                self.executive.stop = True
            self.loop.spin_once(0.02)
            self.take_plans()
            self.say_armed()
            if time.monotonic() >= next_diag:
                next_diag += 1.0
                self.publish_diagnostics()
                self.write_progress()
            if not self.stream_proc.is_alive() and not self.executive.stop:
                self.log.error("the streamer process died: stopping the loop")
                self.executive.stop = True
        self.rt_thread.join()

    def write_progress(self) -> None:
        """``<executive.mcap>.progress``: {done, total} ticks, for ``ehs up``'s progress bar."""
        path, ex = self.cfg["executive.mcap"], self.executive
        if path and ex is not None and self.driver.n_ticks:
            done = ex.counters["ticks"] + ex.counters["missed_deadlines"]
            Path(path).with_suffix(".progress").write_text(
                json.dumps({"done": done, "total": self.driver.n_ticks})
            )

    def say_armed(self) -> None:
        armed = self.executive.pump_follows
        if armed != self.armed_said:
            self.armed_said = armed
            self.pub_armed.publish(self._Bool(data=armed))

    def status(self) -> dict[str, Any]:
        ex = self.executive
        out: dict[str, Any] = {} if ex is None else ex.status()
        out.update(self.planner.counters)
        out["driver"] = self.driver_name
        out["ring_rows"] = len(self.ring) if self.ring.shm is not None else 0
        out.update(self.driver.health())
        out.update({f"rt_{k}": v for k, v in self.rt_report.items()})
        out.update(self.requests.values())
        return out

    def publish_diagnostics(self) -> None:
        values = self.status()
        fault = values.get("fault")
        level = 2 if fault else (1 if values.get("ring_overflows") else 0)
        text = f"FAULT {fault}" if fault else f"{self.law_name} + {self.driver_name} in-process"
        refused = self.requests.alarm_text()
        if refused:
            level, text = 2, text + refused
        stamp = time.time_ns()
        if self.mode == "sim" and self.executive is not None:
            stamp = self.executive.k * self.executive.h_ns
        self.pub_diag.publish(
            diagnostic_array(stamp, "ehs: controller", self.law_name, level, text, values)
        )

    def close(self) -> None:
        ex = self.executive
        if ex is not None:
            ex.stop = True
            if self.rt_thread is not None:
                self.rt_thread.join(timeout=10.0)
            self.say_armed()
        self.planner.close()
        for _, table in self.plans.values():
            table.shm.unlink()
        try:
            self.publish_diagnostics()
        except Exception as err:  # noqa: BLE001 - the log below matters more
            self.log.warning(f"final diagnostics not published: {err}")
        if self.stream_proc is not None:
            final = {k: str(v) for k, v in self.status().items()}
            final["stopped_early"] = ex.stopped_early if ex is not None else ""
            final["n_ticks"] = str(self.driver.n_ticks)
            self.ring.finish()
            try:
                self.stream_conn.send(final)
                if self.stream_conn.poll(120.0):
                    self.stream_result = self.stream_conn.recv()
            except (OSError, EOFError) as err:
                self.stream_result = {"error": f"streamer gone: {err}"}
            self.stream_proc.join(timeout=10.0)
        self.ring.close()
        self.driver.close()
        error = self.stream_result.get("error")
        if error:
            raise EhsError(f"the streamer failed: {error}")
        self.log.info(f"stopped: {self.status()}")


def _noop(_: Any) -> None:
    """Placeholder callback: the wait loop dispatches messages itself."""


def peek_driver(node: Any) -> str:
    """The ``driver`` parameter as given (``-p driver:=X`` or a parameter file), before the
    node declares its parameters (the driver decides which sections it declares)."""
    value = dict(getattr(node, "_parameter_overrides", {})).get("driver")
    return "topic" if value is None else str(value.value)


def build(node: Any, args: Sequence[str], own: str) -> Any:
    """The controller node for ``driver``: the topic node, or this in-process shell."""
    from ehs_control.ros.node_params import declare_sections

    name = peek_driver(node)
    if name == "topic":
        return None
    cls = driver_class(name)
    extra = tuple(dict.fromkeys((cls.section, *cls.extra_sections)))
    sections = declare_sections(node, own, extra, args)
    return InProcessNode(node, sections, name)
