"""The whole suite: on a fresh machine (empty kernel cache) the renderer's, localiser's and
controller's kernels are compiled first, in parallel processes (testbed.warmup), instead of one
after the other by the first tests that call them."""


def pytest_sessionstart(session):
    if session.config.getoption("collectonly", False):
        return
    from testbed import kernel_cache
    from testbed.loop.scenario import DEFAULT_SCENARIO, load_scenario
    from testbed.warmup import precompile

    if kernel_cache.cache_is_empty():
        precompile(load_scenario(DEFAULT_SCENARIO))
