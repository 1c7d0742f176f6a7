import os
from pathlib import Path

# PoCL reads its cache location once, at first load: before anything imports pyopencl.
os.environ.setdefault("POCL_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".cache" / "pocl"))

import pytest  # noqa: E402

from clsway import runtime as _runtime  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _runtimes():
    # In CI a missing OpenCL device is a failure, not a skip: this raises DeviceError at collection.
    return _runtime.all_runtimes()


RUNTIMES = _runtimes()


@pytest.fixture(params=RUNTIMES, ids=[r.description for r in RUNTIMES])
def rt(request):
    """Every kernel test runs on every OpenCL device present."""
    return request.param


@pytest.fixture(scope="session")
def broadleaf():
    from clsway.trees import generate
    return generate("broadleaf", seed=0)


@pytest.fixture(scope="session")
def conifer():
    from clsway.trees import generate
    return generate("conifer", seed=0)
