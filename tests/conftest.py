import os
import tempfile

import numpy as np
import pytest

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.reference import ReferenceDAE
from deltabench.files import CHECK_FORMATS

# Every JSON any test writes, in this process, its xdist workers and the verbs they start, is
# validated against its format's schema before it is written (deltabench.files): the schemas
# are checked against the real outputs of the verbs that the tests run.
os.environ[CHECK_FORMATS] = "1"
# The CAD that robot files without bodies get (deltabench.cad.build.bodies_for) is cached
# outside the user's home: one folder for this machine's test runs, its xdist workers and verbs.
os.environ.setdefault("DELTABENCH_CACHE", os.path.join(tempfile.gettempdir(), "deltabench-tests-cache"))


def pytest_configure(config):
    """Under pytest-xdist each worker has one core's share: BLAS and numba's parallel kernels
    with a thread per core in each of two workers oversubscribed the machine and spun (after
    4 min two such workers had run 63 tests, one process 140; measured), as the campaign's
    workers would."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # the verbs the tests run as subprocesses: the same share of BLAS (not NUMBA_NUM_THREADS:
        # numba re-reads it at every compilation and refuses a change once its threads run)
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = "1"
        from deltabench.engines.compile import one_thread_per_worker

        one_thread_per_worker()  # what the campaign's process-pool workers do, for the same reason
    elif getattr(config.option, "numprocesses", None) and not getattr(config.option, "collectonly", False):
        # the xdist controller, before its workers start: on a cold cache each worker compiled
        # the same kernels at the same time; here each engine's kernel group compiles once, the
        # groups side by side, and the workers load them from the on-disk cache
        from deltabench.engines.compile import cold, precompile

        precompile(cold(["fastpath", "reference"]), workers=2)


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
