"""The lighting worker's queue of jobs, in submission order, where a newer light job makes the
older ones stale (see :mod:`ar_relight.pipeline.lighting` for the jobs and what superseded
means to a rebuild already running)."""

import collections
import threading
from dataclasses import dataclass, field

# Jobs that say what the light is: a newer one supersedes every older one.
LIGHT_JOBS = ("sequence", "env")


@dataclass(eq=False)
class Job:
    kind: str  # view, sequence, env, budget, table, close
    key: str
    payload: object
    available: float  # perf_counter time its input became available
    force: bool = False
    reason: str | None = None
    index: int | None = None  # a view's, in its sequence
    serial: int = 0  # order of submission
    event: dict | None = field(default=None, repr=False)


class Superseded(Exception):
    """A newer light job came: the running rebuild stops here."""


class JobQueue:
    """Jobs in order for one consumer thread; :attr:`newest` is the serial of the newest light
    job (any older one is stale) and :attr:`newest_key` its key."""

    def __init__(self):
        self._cv = threading.Condition()  # the job queue and its counts
        self._jobs = collections.deque()
        self._unfinished = 0
        self._serial = self.newest = 0
        self.newest_key = None
        self._dropped = []  # (job, key of the job that superseded it), to report

    def put(self, job):
        """Queue ``job`` (its serial given here); a light job drops the queued ones it makes
        stale."""
        with self._cv:
            self._serial += 1
            job.serial = self._serial
            if job.kind in LIGHT_JOBS:
                self._supersede_queued(job)
                self.newest, self.newest_key = job.serial, job.key
            self._jobs.append(job)
            self._unfinished += 1
            self._cv.notify_all()

    def _supersede_queued(self, job):
        """Drop the queued light jobs ``job`` makes stale, and the views of their sequences
        (called with the queue's lock held; reported by the consumer, :meth:`take`)."""
        stale = [j for j in self._jobs if j.kind in LIGHT_JOBS]
        keys = {j.key for j in stale} - {job.key}
        gone = [j for j in self._jobs if j.kind in LIGHT_JOBS
                or (j.kind == "view" and j.key in keys)]
        for j in gone:
            self._jobs.remove(j)
        self._unfinished -= len(gone)
        forced = [j for j in stale if j.force]
        if forced and not job.force:  # what the user asked for is not lost
            job.force, job.reason = True, job.reason or forced[-1].reason
        self._dropped += [(j, job.key) for j in gone]

    def take(self):
        """The next job (waiting for one) and the (job, superseded by) pairs dropped since
        the last take."""
        with self._cv:
            while not self._jobs:
                self._cv.wait()
            job = self._jobs.popleft()
            dropped, self._dropped = self._dropped, []
        return job, dropped

    def done(self):
        """The job taken last is finished."""
        with self._cv:
            self._unfinished -= 1
            self._cv.notify_all()

    def join(self):
        """Wait until every queued job is done (or dropped)."""
        with self._cv:
            while self._unfinished:
                self._cv.wait()
