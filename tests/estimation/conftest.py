import pytest

from groundstation import config


@pytest.fixture(scope="session")
def cfg():
    """The shipped defaults: the tests check the tuning the ground station flies with."""
    return config.load()
