"""`slip`: a score from how far the measured body velocity is from the commanded one."""

import math

from pydantic import Field

from wvn_plugins import Params, RobotState, Score, ScoredState, hookimpl


class Slip(Score):
    """tau = exp(-|v - cmd| / scale): 1 where the robot moves as commanded, towards 0 where it slips."""

    name = "slip"

    class Params(Params):
        scale: float = Field(0.3, gt=0, description="velocity error (m/s) at which tau falls to 1/e")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.cmd: tuple[float, float] | None = None  # the newest command: it may come in its own samples
        # the states it could not use, by cause; the runtime reports them as score_<cause> in metrics.json
        self.skipped = {"no_pose": 0, "no_command": 0, "non_finite": 0}

    def update(self, state: RobotState) -> list[ScoredState]:
        # v, cmd and T_world_base may each be None in a sample (streams at different rates)
        if state.cmd is not None:
            self.cmd = state.cmd
        if state.v is None:
            return []  # nothing measured in this sample: nothing to score
        if state.T_world_base is None:
            self.skipped["no_pose"] += 1
            return []
        if self.cmd is None:
            self.skipped["no_command"] += 1
            return []
        error = math.hypot(state.v[0] - self.cmd[0], state.v[1] - self.cmd[1])
        if not math.isfinite(error):
            self.skipped["non_finite"] += 1
            return []
        return [ScoredState(t=state.t, T_world_base=state.T_world_base, tau=math.exp(-error / self.params.scale))]

    def state_dict(self) -> dict:
        """What a checkpoint keeps, so that `wvn run --resume` goes on where it stopped."""
        return {"cmd": self.cmd, "skipped": dict(self.skipped)}

    def load_state_dict(self, state: dict) -> None:
        self.cmd, self.skipped = state["cmd"], dict(state["skipped"])


@hookimpl
def register_scores(register):
    register(Slip)
