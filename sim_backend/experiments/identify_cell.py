"""``cotrans identify``'s steps on a world in lockstep: the physics stepped by the commands, no sockets.

:class:`WorldCell` is a :class:`bridge.identify.procedure.Cell` on a
:class:`~sim_backend.world.physics.SawyerWorld`: the command law is sampled every ``command_period_s``
(as the Zenoh link sends it), the joint states are recorded when the world's encoders sample them
(``joint_states.publish_hz``), and each with the wrench as the bridge puts it, the mean of the newest
``average_records`` sensor records (one per physics step, the emulated Net F/T's 1 kHz). The tests
check the estimators against the plant's true figures on it; the robustness matrix can identify a
plant on it. Times are the world's (s).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from bridge.identify.procedure import CommandLaw, Record
from controller.robot_model import SawyerModel
from sim_backend.world.physics import SawyerWorld


class WorldCell:
    """A lockstep cell on ``world``, its tool frame from ``model`` (the controller profile's kinematics)."""

    def __init__(self, world: SawyerWorld, model: SawyerModel, command_period_s: float = 0.002,
                 average_records: int = 2, speed_ratio: float = 0.5) -> None:
        self.world, self.model = world, model
        self.lower, self.upper = world.lower.copy(), world.upper.copy()
        self.velocity_limit = world.v_max * speed_ratio
        self._every = max(1, int(round(command_period_s / world.dt)))
        self._recent: deque[np.ndarray] = deque(maxlen=average_records)

    def tool_rotation(self, q: np.ndarray) -> np.ndarray:
        return self.model.tool_pose(np.asarray(q, float))[1]

    def run(self, law: CommandLaw, duration_s: float) -> Record:
        w = self.world
        start = w.time_s
        jt, qs, dqs, wt, ws, ct, cs = [], [], [], [], [], [], []
        last_stamp = w.joint_states_time_s
        q_latest: np.ndarray | None = np.array(w.q, float)
        for k in range(int(round(duration_s / w.dt))):
            if k % self._every == 0:
                cmd = np.clip(np.asarray(law(w.time_s - start, q_latest), float), -self.velocity_limit,
                              self.velocity_limit)
                w.set_command(cmd)
                ct.append(w.time_s)
                cs.append(cmd)
            w.step()
            self._recent.append(np.array(w.wrench, float))
            if w.joint_states_time_s != last_stamp:
                last_stamp = w.joint_states_time_s
                q_latest = np.array(w.q, float)
                jt.append(last_stamp)
                qs.append(q_latest)
                dqs.append(np.array(w.dq, float))
                wt.append(w.time_s)
                ws.append(np.mean(self._recent, axis=0))
        return Record(np.array(jt), np.array(qs).reshape(-1, 7), np.array(dqs).reshape(-1, 7), np.array(wt),
                      np.array(ws).reshape(-1, 6), np.array(ct), np.array(cs).reshape(-1, 7))
