"""Fixtures of the renderer tests."""

import pytest
from render_helpers import MujocoReference


@pytest.fixture(scope="session")
def mujoco_reference():
    made = []

    def make(instrument, camera):
        ref = MujocoReference(instrument, camera)
        made.append(ref)
        return ref

    yield make
    for ref in made:
        ref.close()
