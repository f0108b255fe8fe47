"""docs/your-robot.md, section 6: ServoController in a loop of one's own."""

import numpy as np

from vmj import LocalJacobianEstimator, ServoController
from vmj.sim.features import geometric_features
from vmj.sim.scene import default_scene

scene = default_scene()  # stands in for the arm and its tracker


def see(q):  # the tracker: u, v of each marker, NaN when it is lost
    s, visible = geometric_features(scene, q[None, :])
    return np.where(np.repeat(visible[0], 2), s[0], np.nan)


lo, hi = scene.region
q = lo.copy()  # where the arm is
ctl = ServoController(
    goal=see(hi),  # s*: the features seen with the arm at the goal
    estimator=LocalJacobianEstimator("irls-gm", k=50, weighting="marker"),
    gain=0.3,
    max_step=0.02,
    joint_limits=(scene.robot.lower_array, scene.robot.upper_array),
    control="robust",
)
for _ in range(300):
    dq = ctl.step(q, see(q))  # records (q, s), estimates J, returns the command
    if ctl.status in ("converged", "diverged"):
        break
    q = q + dq  # send the increment to the arm
print(f"{ctl.status}: {ctl.memory_size} pairs seen, control error {ctl.control_error:.2f} px")
