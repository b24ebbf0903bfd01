"""Shared fixtures: one arm, table, camera and DMP for the whole test session.

Building an :class:`imagery.Arm` parses the URDF and builds pytorch-kinematics
chains, so the objects are created once and shared (none of them holds state that
a test changes).
"""

import pytest
import torch

import imagery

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
