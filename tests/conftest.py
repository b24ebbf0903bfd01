"""Shared fixtures: one arm, table, camera and DMP for the whole test session.

Building an :class:`imagery.Arm` parses the URDF and builds pytorch-kinematics
chains, so the objects are created once and shared (none of them holds state that
a test changes).  The same goes for the expensive developed infants: the small
ones of :func:`small_infants` are developed once per session (the developed
reference infant is ``_infants.reference``).
"""

import pytest
import torch

import imagery
from imagery.config import DevelopmentConfig, InfantConfig

# The tensors in these tests are tiny (a few configurations, 64x64 images): intra-op
# threads cost more in start-up and contention than they gain, and on the 2-core CI
# machine they fight the test process itself. One thread makes the suite faster and
# its timings steadier.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def arm():
    return imagery.Arm()


@pytest.fixture(scope="session")
def table(arm):
    return imagery.Table(arm)


@pytest.fixture(scope="session")
def camera(arm):
    return imagery.Camera(arm)


@pytest.fixture(scope="session")
def dmp():
    return imagery.DMP()


@pytest.fixture(scope="session")
def playground():
    from imagery.playground import shared_playground

    return shared_playground()


#: A quick stage A: enough to learn something, small enough to develop in a second.
SMALL = InfantConfig(
    development=DevelopmentConfig(max_exploration_batches=6, epochs=2, min_epochs=1, competence_rollouts=3)
)


@pytest.fixture(scope="session")
def small_infants():
    """Three small 22-month infants developed once per session: seeds 5, 5 and 6 (do not change them)."""
    from imagery.infant import Infant

    return [Infant(22, seed, SMALL).develop() for seed in (5, 5, 6)]
