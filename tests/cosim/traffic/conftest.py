import pytest

from .synthetic import write_synthetic


@pytest.fixture(scope="session")
def model_file(tmp_path_factory):
    """The synthetic model's parameter file (tests/cosim/traffic/synthetic.py)."""
    return str(write_synthetic(tmp_path_factory.mktemp("traffic") / "synthetic_uncor.txt"))
