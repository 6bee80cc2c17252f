import pytest

from services.robot_bridge.sim.cell import SimCell


@pytest.fixture(scope="session")
def cell() -> SimCell:
    """One compiled cell for the whole session (compiling the meshes takes ~1 s); tests reset it."""
    c = SimCell()
    yield c
    c.close()
