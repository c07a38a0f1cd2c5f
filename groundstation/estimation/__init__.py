"""External force and torque estimation from mocap poses (the paper's 18-state UKF, Sec. II-D),
and from the vehicle's accelerometer when it is streamed (imu.py)."""

from groundstation.estimation.commands import CommandHistory
from groundstation.estimation.estimator import ForceEstimator
from groundstation.estimation.imu import ImuQueue, ImuSample
from groundstation.estimation.state import EstimatorState, PredictedState, UpdateResult
from groundstation.estimation.stock import StockUKF

__all__ = ["CommandHistory", "EstimatorState", "ForceEstimator", "ImuQueue", "ImuSample", "PredictedState",
           "StockUKF", "UpdateResult"]
