"""The `sim` link plug-in: `twip-record --port sim` records the simulated robot in process.

The robot runs against the wall clock in a thread and speaks TWIP/1 on a real
pseudo-terminal, which the recorder opens like any serial port. Its ground
truth does not travel over the link: `poll()` writes it to `/sim/truth`
straight from the model. The robot is left in the trial's `world` for the
simulated camera (`sim.camera_source`). The numba kernel is compiled (or
loaded from its cache) here, before the recorder opens the trial file, so the
trial never contains a compile stall.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from typing import Any

from recorder import contract
from recorder.core import TrialRecorder
from recorder.mission import NAVIGATION, Mission
from recorder.plugins import WORLD_ROBOT, TrialContext
from sim.live import LiveSim, PtyEndpoint, warm_up_kernel
from sim.robot import SimRobot, TrialSetup


class SimLinkSource:
    """The simulated robot behind a pty, for one trial."""

    source_label = "sim"
    robot_id = "twip-sim"

    def __init__(self, ctx: TrialContext) -> None:
        o = ctx.options
        self.compile_s = warm_up_kernel()  # before any telemetry exists
        setup = TrialSetup(
            scenario=o.scenario,
            controller=o.controller,
            payload_g=o.payload_g,
            payload_side=o.payload_side,
            seed=o.seed if o.seed is not None else int(time.time()) % 100000,
            baud=o.baud,
        )
        make_robot: Callable[[TrialSetup], SimRobot] = SimRobot
        self.link_baud: int | None = o.baud  # the robot's UART speed (the pty ignores it)
        fw = getattr(o, "firmware", None)
        if fw is not None:  # the sketch under simavr in place of the Python firmware model
            from sim.cli import firmware_conflicts
            from sim.fil import check_firmware
            from sim.fil_kernel import warm_up
            from sim.fil_robot import make_robot as fil_factory

            firmware_conflicts(o.baud, 25.0)
            warm_up()
            factory = fil_factory(check_firmware(fw))
            make_robot, self.link_baud = factory, factory.baud
        self.robot = make_robot(setup)
        self._truth: queue.Queue[dict[str, float]] = queue.Queue()
        self.endpoint = PtyEndpoint()
        self.live = LiveSim(self.robot, self.endpoint, truth=self._truth, make_robot=make_robot)
        self.port = self.endpoint.path
        self.default_duration_s: float | None = self.robot.scenario.duration_s
        self.max_mission_s: float | None = self.robot.scenario.duration_s
        self.default_mission: Mission | None = NAVIGATION if o.scenario == "navigation" else None
        ctx.world[WORLD_ROBOT] = lambda: self.live.robot

    def metadata(self) -> dict[str, dict[str, str]]:
        return {contract.META_SIM: self.robot.metadata()}

    def start(self) -> None:
        self.live.start()

    def poll(self, rec: TrialRecorder) -> None:
        robot = self.live.robot
        if self.live.armed and hasattr(robot, "pop_world_events"):  # firmware in the loop
            for t_s, kind, text in robot.pop_world_events():
                t_ns = self.live.epoch_ns + int(t_s * 1e9)
                rec.trial_event(kind, f"{text} (simulator)", t_ns, t_robot_ms=robot.millis(t_s))
        while True:
            try:
                tr = self._truth.get_nowait()
            except queue.Empty:
                return
            t_ns = self.live.epoch_ns + int(tr["t_s"] * 1e9)
            rec.writer.write(contract.SIM_TRUTH.name, tr, t_ns, t_ns)

    def __enter__(self) -> SimLinkSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.live.stop()
        self.endpoint.close()
