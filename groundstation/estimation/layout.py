"""Index layout of the estimator's 18-state vector and 6-D measurement.

x = [position NED m | velocity NED m/s | body rates FRD rad/s | attitude error δθ body FRD rad |
     external force NED N | external torque FRD N·m]; the attitude is q = q_ref ⊗ exp(δθ) with
q_ref held by the filter. z = [position NED m | attitude error δθ FRD rad].
"""

from __future__ import annotations

import numpy as np

N_STATE = 18
POS = slice(0, 3)
VEL = slice(3, 6)
RATES = slice(6, 9)
ATT = slice(9, 12)
FORCE = slice(12, 15)
TORQUE = slice(15, 18)

N_MEAS = 6
MEASURED = np.r_[0:3, 9:12]  # state indices that z observes directly: h(x) = x[MEASURED]
