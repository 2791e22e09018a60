"""One module per job a user runs, each a typed Python function that makes every check and does
all the work: ``train``, ``evaluate`` (run folders), ``external`` (any policy), ``attack`` (the
force setting), ``render``, ``demo`` and ``sweep``. The two doors, ``m2td3.cli`` and ``m2td3.api``,
only translate arguments and print (docs/architecture.md)."""

#: The module that runs a child job from its spec (``python -P -m m2td3.workflows.jobs SPEC``):
#: named here, apart from that module, so that the workflows that start jobs (``train``'s
#: background evaluation, ``sweep``) name it without importing the workflows it calls.
JOB_MODULE = "m2td3.workflows.jobs"
