import os

import numpy as np
import pytest

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.reference import ReferenceDAE


def pytest_configure(config):
    """Under pytest-xdist each worker has one core's share: BLAS and numba's parallel kernels
    with a thread per core in each of two workers oversubscribed the machine and spun (the
    suite took longer on 2 workers than on one, measured), as the campaign's workers would."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
            os.environ[var] = "1"  # the verbs the tests run as subprocesses: the same share
        import numba
        from threadpoolctl import threadpool_limits

        numba.set_num_threads(1)
        threadpool_limits(1)


@pytest.fixture(scope="session")
def paper_desc():
    return RobotDescription.paper()


@pytest.fixture(scope="session")
def fastpath(paper_desc):
    return FastPath(paper_desc)


@pytest.fixture(scope="session")
def reference(paper_desc):
    return ReferenceDAE(paper_desc)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20261214)
