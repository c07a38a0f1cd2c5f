"""External force and torque estimation from mocap poses: the paper's 18-state UKF (Sec. II-D)."""

from groundstation.estimation.estimator import ForceEstimator
from groundstation.estimation.state import EstimatorState, PredictedState, UpdateResult
from groundstation.estimation.stock import StockUKF

__all__ = ["EstimatorState", "ForceEstimator", "PredictedState", "StockUKF", "UpdateResult"]
