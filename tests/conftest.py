import pytest


@pytest.fixture
def one_torch_thread():
    """One torch thread: small ops are faster and the suite does not fight other jobs."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
