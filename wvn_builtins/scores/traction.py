"""Traction: how closely the robot follows its velocity command (paper Eq. 1-2, docs/supervision.md)."""

from __future__ import annotations

import math
import warnings
from collections import deque
from typing import Literal

import numpy as np
from pydantic import Field, model_validator
from scipy.special import expit

from wvn_plugins import InputError, Params, Pose, RobotState, Score, ScoredState, hookimpl


MAX_SCALE = 1e6  # time-aware filter: a longer gap than 1e6 reference periods forgets as much as this one


class TractionScore(Score):
    """Velocity-tracking error, smoothed by a 1-D Kalman filter, through a sigmoid.

    Error: ``e = 1/2 ((cmd_vx - vx)^2 + (cmd_vy - vy)^2) / max_velocity`` (the mean of the
    squared differences); ``tau = clamp(sigmoid(-k (x - v_thr)), tau_min, tau_max)`` with x
    the filtered error. The Kalman filter has A = 1 and a Huber-weighted gain: with
    ``r = |innovation| / sqrt(R)`` the gain is scaled by ``min(1, huber_delta / r)``.

    Streams: measured (``v``) and commanded (``cmd``) velocities may arrive in separate
    samples at their own rates. Each measured sample is paired with one command:

    - ``pairing: nearest`` (release): the command nearest in time, ties to the earlier. A
      measurement at t_m waits until the stream reaches ``2 t_m - t_cmd`` (t_cmd: the
      newest command before it), as no later command can then be nearer; in practice one
      command period at most. A sample carrying both is paired at once.
    - ``pairing: latest``: the newest command at or before the measurement; no wait.

    Before the first command, measurements wait for it. A measurement whose command is
    more than ``max_pair_gap`` seconds away is dropped.

    Filter: ``filter: per_sample`` (release) runs one step per measured sample with Q and R
    as given, so its smoothing depends on the sensor rate (at 400 Hz it follows the gait).
    ``filter: time_aware`` scales Q by dt / reference_period and R by reference_period / dt
    (dt: time since the previous measurement), which behaves at any rate like the release
    filter run every reference_period seconds: its time constant is about
    ``reference_period * sqrt(R / Q)`` (1 s with the defaults).

    Rate: ``rate: 10`` scores at most 10 measured samples a second, as the release's
    learning node does (its supervision callback drops a robot state less than
    1 / supervision_callback_rate after the last one it took): a measured sample within
    1 / rate seconds of the last one taken never reaches the filter. Null: every sample.

    Output: one `ScoredState` per measured sample that carries a pose (in recordings every
    measured sample carries the odometry pose). A measured sample without a pose still
    updates the filter but emits nothing.

    Bad input: a non-finite velocity is skipped and never reaches the filter; timestamps
    that go backwards raise `InputError`. `skipped` counts, by cause, the measurements that
    emitted no score: ``v_not_finite``, ``no_command``, ``no_pose`` (``cmd_not_finite``
    counts dropped commands).
    """

    name = "traction"

    class Params(Params):
        k: float = Field(20.0, gt=0, description="steepness of the sigmoid on the filtered error")
        v_thr: float = Field(0.25, ge=0, description="filtered error at which tau = 0.5")
        max_velocity: float = Field(1.0, gt=0, description="m/s; the squared-velocity error is divided by this (release: 1)")
        process_noise: float = Field(0.1, gt=0, description="Kalman Q, per step (per reference_period when time-aware)")
        measurement_noise: float = Field(10.0, gt=0, description="Kalman R, per step (per reference_period when time-aware)")
        x0: float = Field(0.0, ge=0, description="initial filtered error")
        p0: float = Field(0.1, ge=0, description="initial variance of the filtered error")
        huber_delta: float | None = Field(
            0.5, gt=0, description="Huber threshold on the normalised innovation; null: plain Kalman gain"
        )
        tau_min: float = Field(0.001, ge=0, le=1, description="lower clamp of tau")
        tau_max: float = Field(1.0, ge=0, le=1, description="upper clamp of tau")
        pairing: Literal["nearest", "latest"] = Field(
            "nearest", description="command paired with a measurement: 'nearest' in time (release) or 'latest' before it"
        )
        max_pair_gap: float = Field(0.5, gt=0, description="drop a measurement with no command within this many seconds")
        filter: Literal["time_aware", "per_sample"] = Field(
            "time_aware", description="'time_aware': noise scaled by dt; 'per_sample': one fixed step per sample (release)"
        )
        reference_period: float = Field(
            0.1, gt=0, description="time_aware: the sample period at which Q and R apply as given, s"
        )
        rate: float | None = Field(
            None, gt=0, description="take at most this many measured samples a second, the others unscored "
            "(release learning node: 10); null: every sample"
        )

        @model_validator(mode="after")
        def _clamp_order(self):
            if self.tau_min > self.tau_max:
                raise ValueError(f"tau_min = {self.tau_min} must not exceed tau_max = {self.tau_max}")
            return self

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self._x = self.params.x0
        self._P = self.params.p0
        self._t_filter: float | None = None  # time of the last filter step
        self._t_last: float | None = None  # time of the last sample seen
        self._t_taken: float | None = None  # time of the last measured sample taken (rate)
        self._command: tuple[float, float, float] | None = None  # (t, vx, vy) of the newest command
        self._pending: deque[tuple[float, tuple[float, float], Pose | None]] = deque()
        self.skipped = {"v_not_finite": 0, "cmd_not_finite": 0, "no_command": 0, "no_pose": 0}

    @property
    def tau(self) -> float:
        """The score of the current filter state."""
        p = self.params
        return min(max(float(expit(-p.k * (self._x - p.v_thr))), p.tau_min), p.tau_max)

    def update(self, state: RobotState) -> list[ScoredState]:
        t = float(state.t)
        if not math.isfinite(t) or (self._t_last is not None and t < self._t_last):
            raise InputError(
                f"traction score: robot state at t = {t} s comes after one at t = {self._t_last} s; "
                "states must be finite and in time order (sort states.csv by t)"
            )
        self._t_last = t
        out: list[ScoredState] = []
        if state.cmd is not None:
            if np.all(np.isfinite(state.cmd)):
                command = (t, float(state.cmd[0]), float(state.cmd[1]))
                while self._pending:  # every waiting measurement now knows its nearest command
                    measurement = self._pending.popleft()
                    out += self._pair(measurement, self._choose(measurement[0], command))
                self._command = command
            else:
                self._skip("cmd_not_finite", f"commanded velocity {state.cmd} at t = {t} s is not finite")
        if state.v is not None and self._takes(t):
            if np.all(np.isfinite(state.v)):
                self._pending.append((t, (float(state.v[0]), float(state.v[1])), state.T_world_base))
            else:
                self._skip("v_not_finite", f"measured velocity {state.v} at t = {t} s is not finite")
        return out + self._pair_ready(t)

    def _takes(self, t: float) -> bool:
        """Whether a measured sample at t passes the `rate` limit (and is then the last one taken)."""
        if self.params.rate is not None and self._t_taken is not None and t - self._t_taken < 1.0 / self.params.rate:
            return False
        self._t_taken = t
        return True

    def flush(self) -> list[ScoredState]:
        """Pair what still waits with the newest command: no nearer one will come."""
        out: list[ScoredState] = []
        while self._pending:
            out += self._pair(self._pending.popleft(), self._command)
        return out

    def _choose(self, t_m: float, later: tuple) -> tuple:
        """The command for a measurement at t_m between the newest one and a `later` one."""
        earlier = self._command
        if earlier is None or (self.params.pairing == "nearest" and later[0] - t_m < t_m - earlier[0]):
            return later
        return earlier

    def _pair_ready(self, now: float) -> list[ScoredState]:
        out: list[ScoredState] = []
        while self._pending:
            t_m = self._pending[0][0]
            waited = now - t_m
            if waited <= self.params.max_pair_gap and (
                self._command is None or (self.params.pairing == "nearest" and waited < t_m - self._command[0])
            ):
                break  # a command still to come could be its pair (the first one, or a nearer one)
            out += self._pair(self._pending.popleft(), self._command)
        return out

    def _pair(self, measurement, command) -> list[ScoredState]:
        t, (vx, vy), pose = measurement
        if command is None or abs(command[0] - t) > self.params.max_pair_gap:
            self._skip("no_command", f"measurement at t = {t} s has no command within max_pair_gap")
            return []
        dx, dy = command[1] - vx, command[2] - vy
        error = 0.5 * (dx * dx + dy * dy) / self.params.max_velocity  # * not **: overflows to inf, never raises
        if not math.isfinite(error):  # |v| near 1e154 m/s: a broken sensor, not a velocity
            self._skip("v_not_finite", f"velocity error of v = ({vx}, {vy}) at t = {t} s overflows")
            return []
        self._filter(t, error)
        if pose is None:
            self.skipped["no_pose"] += 1
            return []
        return [ScoredState(t, pose, self.tau)]

    def _filter(self, t: float, error: float) -> None:
        p = self.params
        if p.filter == "per_sample":
            scale = 1.0
        else:
            dt = p.reference_period if self._t_filter is None else t - self._t_filter
            scale = min(dt / p.reference_period, MAX_SCALE)  # a gap of 1e300 s must not make P infinite
        self._t_filter = t
        if scale == 0:
            return  # a second measurement at the same instant carries no new time to average over
        P = self._P + p.process_noise * scale
        R = p.measurement_noise / scale
        innovation = error - self._x
        r = abs(innovation) / math.sqrt(R)
        weight = 1.0 if p.huber_delta is None or r <= p.huber_delta else p.huber_delta / r
        gain = weight * P / (P + R)
        self._x += gain * innovation
        self._P = (1 - gain) * P

    def _skip(self, kind: str, what: str) -> None:
        self.skipped[kind] += 1
        if self.skipped[kind] == 1:  # warn once per cause; the counts tell the rest
            warnings.warn(
                f"traction score: {what}; skipped (further ones are counted in skipped['{kind}'])",
                RuntimeWarning,
                stacklevel=3,
            )

    def state_dict(self) -> dict:
        pending = [[t, *v, None if pose is None else pose.matrix.ravel().tolist()] for t, v, pose in self._pending]
        return {
            "x": self._x,
            "P": self._P,
            "t_filter": self._t_filter,
            "t_last": self._t_last,
            "t_taken": self._t_taken,
            "command": None if self._command is None else list(self._command),
            "pending": pending,
            "skipped": dict(self.skipped),
        }

    def load_state_dict(self, state: dict) -> None:
        self._x, self._P = float(state["x"]), float(state["P"])
        self._t_filter, self._t_last = state["t_filter"], state["t_last"]
        self._t_taken = state.get("t_taken")  # absent in checkpoints of 0.1
        self._command = None if state["command"] is None else tuple(state["command"])
        self._pending = deque(
            (t, (vx, vy), None if pose is None else Pose(np.array(pose, dtype=np.float64).reshape(4, 4)))
            for t, vx, vy, pose in state["pending"]
        )
        self.skipped = dict(state["skipped"])


@hookimpl
def register_scores(register):
    register(TractionScore)
