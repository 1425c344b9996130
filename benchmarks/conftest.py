"""pytest configuration of the benchmarks (``python benchmarks/run.py``)."""


def pytest_configure(config):
    config.addinivalue_line("markers", "long: a benchmark of minutes on the old code "
                                       "(run.py --skip-long leaves it out)")
