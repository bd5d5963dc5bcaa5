import numpy as np
import pytest

from deltabench.engines.fastpath import FastPath
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.reference import ReferenceDAE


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
