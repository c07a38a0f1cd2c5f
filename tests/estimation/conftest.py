import pytest

from groundstation import config

ACCEL_SIGMA_M_S2 = 0.3


@pytest.fixture(scope="session")
def cfg():
    """The shipped defaults: the tests check the tuning the ground station flies with; its
    accelerometer is a 0.3 m/s² one (in flight the hover calibration measures the real one)."""
    return config.load(overrides=[f"estimator.accel_meas_noise_m_s2={ACCEL_SIGMA_M_S2}"])
