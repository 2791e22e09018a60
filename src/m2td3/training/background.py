"""Learning curves while a run trains (``m2td3 train --evaluate-every N``).

As each N-th checkpoint is written (and the last one), it is evaluated on the grid in **one
background process** with one worker, so training keeps its core and the evaluation takes the
other: an evaluation job (:mod:`m2td3.run_folder.job`: the run folder and the
:class:`~m2td3.run_folder.request.EvaluationRequest` of that checkpoint, as ``m2td3 evaluate RUN
--checkpoints STEP`` would make it) run by the module :attr:`EvaluateEvery.job` names. That
module sits on a floor above this one (it calls the evaluation's workflow), so this floor never
names it: the workflow that sets up the background evaluation gives its name
(docs/architecture.md, "Child jobs"). The evaluation is an ordinary one:
it reads only checkpoints the manifest lists, writes only into the run's evaluation folder
under that folder's own lock, and caches its grid, so a later ``m2td3 evaluate`` with the same
settings reuses it (the same numbers, bit for bit: it is the same code). Checkpoints wait in a
queue while an evaluation runs. The evaluation writes its R_worst, R_average and R_ref as an
``eval`` record at the checkpoint's step (metrics.jsonl and TensorBoard), as every evaluation
does. When the evaluation folder is in use by another process (an ``m2td3 evaluate RUN`` the user
started beside the training), the checkpoint waits in the queue and is tried again every
:data:`RETRY_SECONDS`, with one line saying so; at the end of training the queue is finished
before ``train`` returns, waiting up to :data:`BUSY_LIMIT_SECONDS` for a busy folder (a
checkpoint still not evaluated then is named with the command that evaluates it). An
interrupted training stops
the evaluation in progress, and so does a training killed outright (``kill -9``: the child
dies with it, at once: :mod:`m2td3.children`, which starts it without ``preexec_fn``, so no
``os.fork`` warning from JAX); its cache is written atomically, so nothing half-written remains.
"""

from __future__ import annotations

import numbers
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import m2td3.children as children
from m2td3.errors import EXIT_IN_USE, M2TD3Error
from m2td3.run_folder import RunFolder
from m2td3.run_folder.job import evaluate_job, spec_text
from m2td3.run_folder.request import EvaluationRequest
from m2td3.scenarios.protocol import LEARNING_CURVE, Protocol

#: Cheap defaults: the learning curve's protocol (m2td3.scenarios.protocol).
DEFAULT_EVAL_POINTS = LEARNING_CURVE.points_per_dim
DEFAULT_EVAL_EPISODES = LEARNING_CURVE.episodes
#: How long a checkpoint waits before its evaluation is tried again in a busy evaluation folder.
RETRY_SECONDS = 5.0
#: How long the end of training waits, in all, for an evaluation folder that stays busy.
BUSY_LIMIT_SECONDS = 1800.0


@dataclass(frozen=True)
class EvaluateEvery:
    """Evaluate every ``every``-th checkpoint step in the background, with these settings, in
    a child running ``job``: the module that runs a job spec (``python -m JOB SPEC``; the
    workflows' :data:`m2td3.workflows.JOB_MODULE`), given by whoever sets up the evaluation."""

    every: int
    points: int = DEFAULT_EVAL_POINTS
    episodes: int = DEFAULT_EVAL_EPISODES
    seed: int = LEARNING_CURVE.seed
    job: str = field(kw_only=True)

    def __post_init__(self) -> None:
        for name in ("every", "points", "episodes"):
            value = getattr(self, name)
            # NumPy integers are integers (taken as the Python ints they equal)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise M2TD3Error(f"evaluate-every {name} must be an integer >= 1, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not isinstance(self.job, str) or not all(map(str.isidentifier, self.job.split("."))):
            raise M2TD3Error(f"evaluate-every job must name a module, got {self.job!r}")

    def request(self, step: int) -> EvaluationRequest:
        """The evaluation of the checkpoint at ``step``: this grid, these episodes and seed, one
        worker (the other core is training's)."""
        protocol = Protocol(self.points, self.episodes, self.seed)
        return EvaluationRequest(protocol=protocol, checkpoints=[step], workers=1)


class BackgroundEvaluator:
    """The queue of checkpoint steps to evaluate and the one process evaluating."""

    def __init__(self, run: RunFolder, settings: EvaluateEvery, total_steps: int):
        self.run, self.settings, self.total_steps = run, settings, total_steps
        self.queue: deque[int] = deque()
        self.current: tuple[int, subprocess.Popen] | None = None
        self.retry_at = 0.0  # a busy evaluation folder: no new start before this time
        self.busy_noted = False
        #: Whether a new evaluation may start now (several seeds' evaluators share one process
        #: slot: ``training.loop.train_seeds``); None: always.
        self.may_start: Callable[[], bool] | None = None

    def checkpoint_written(self, step: int, due: bool | None = None) -> None:
        """Called after a checkpoint file and its manifest entry are written. It is evaluated
        when ``due`` (None: when its step is a multiple of ``every``, or the last)."""
        if due is None:
            due = step % self.settings.every == 0 or step == self.total_steps
        if due:
            self.queue.append(step)
            self._start_next()

    def catch_up(self, due: list[int]) -> list[int]:
        """On resume: the checkpoints among ``due`` (written before the interruption, due for
        evaluation) that have no ``eval`` record, because their evaluation was interrupted or
        never started, are queued first, with one line saying so; returns them."""
        from m2td3.run_folder import read_metrics

        logged = {record.get("step") for record in read_metrics(self.run, "eval")}
        missing = [step for step in due if step not in logged and step not in self.queue]
        if missing:
            steps = ", ".join(f"{step:,}" for step in missing)
            print(f"evaluating step {steps} in the background: not evaluated before the "
                  "interruption", file=sys.stderr)  # fmt: skip
            self.queue.extend(missing)
            self._start_next()
        return missing

    def _start_next(self) -> None:
        if self.current is not None or not self.queue or time.monotonic() < self.retry_at:
            return
        if self.may_start is not None and not self.may_start():
            return
        step = self.queue.popleft()
        spec = evaluate_job(self.run.root, self.settings.request(step))
        self.current = (
            step,
            # one thread, and it dies with this training (kill -9 included): m2td3.children
            children.start(
                self.settings.job,
                spec_text(spec),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            ),
        )

    def poll(self, wait: bool = False) -> list[int]:
        """The steps whose evaluation finished (with ``wait``: every queued one, a busy folder
        waited for up to :data:`BUSY_LIMIT_SECONDS`). A failed one is reported on stderr in one
        line, not raised; one refused because the evaluation folder is in use goes back to the
        queue and is tried again."""
        finished = []
        deadline = time.monotonic() + BUSY_LIMIT_SECONDS
        self._start_next()  # a step waiting out a busy folder, once its time has come
        while self.current is not None or (wait and self.queue):
            if self.current is None:  # waiting out a busy evaluation folder
                if time.monotonic() > deadline:
                    self._give_up()
                    break
                time.sleep(max(0.0, self.retry_at - time.monotonic()))
                self._start_next()
                continue
            step, proc = self.current
            if proc.poll() is None and not wait:
                break
            _, error = proc.communicate()
            self.current = None
            if proc.returncode == 0:
                finished.append(step)
            elif proc.returncode == EXIT_IN_USE:
                self._busy(step, (error or "").strip().splitlines()[-1:])
            else:
                last = (error or "").strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
                print(f"background evaluation of step {step} failed: {last[0]}", file=sys.stderr)
            self._start_next()
        return finished

    def _busy(self, step: int, error: list[str]) -> None:
        """The evaluation folder was in use: the step goes back to the head of the queue."""
        self.queue.appendleft(step)
        self.retry_at = time.monotonic() + RETRY_SECONDS
        if not self.busy_noted:
            self.busy_noted = True
            why = error[0].removeprefix("error: ") if error else "in use by another process"
            print(
                f"background evaluation of step {step} waits: {why}; it is tried again every "
                f"{RETRY_SECONDS:g} s (training goes on)",
                file=sys.stderr,
            )

    def _give_up(self) -> None:
        """The end of training waited :data:`BUSY_LIMIT_SECONDS`: the steps left are named with
        the command that evaluates them (it writes the same records)."""
        steps = ",".join(str(step) for step in self.queue)
        s = self.settings
        print(
            f"background evaluation of step {steps.replace(',', ', ')} not done: the evaluation "
            f"folder stayed in use for {BUSY_LIMIT_SECONDS:g} s; evaluate it with `m2td3 evaluate "
            f"{self.run.root} --checkpoints {steps} --points {s.points} --episodes {s.episodes} "
            f"--seed {s.seed}`",
            file=sys.stderr,
        )
        self.queue.clear()

    def stop(self) -> None:
        """Interrupted: stop the evaluation in progress, forget the queue."""
        self.queue.clear()
        if self.current is not None:
            children.end(self.current[1], "terminate")
            self.current = None
