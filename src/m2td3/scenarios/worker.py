"""``m2td3.scenarios.worker`` (run by :func:`m2td3.children.start`): one worker process of an
:class:`~m2td3.scenarios.vector.OmegaVectorEnv` (its own module, so that running it does not
re-execute :mod:`m2td3.scenarios.vector`, which the package imports)."""

from m2td3.scenarios.vector import worker_main

if __name__ == "__main__":
    worker_main()
