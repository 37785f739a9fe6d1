"""Real-time runs (--realtime): the bench paces its samples at the wall-clock rate, the nav
measures how late each one is.

The bench's start document holds the wall time (Unix time: the nav is another process) at
which its first IMU sample is due; a sample of sim time t is due at epoch + (t - t0). The
bench's own sleeps use the monotonic clock. A sample's latency is its arrival at the nav
minus its due time; its deadline is missed when the nav has processed it later than one
IMU period after its due time.

The latency path (the bench's pacing, the router, the nav) is put on the clock as the run
starts (on_the_clock): the garbage collector kept off what the process holds, and its
threads under SCHED_FIFO where the process may ask for it; on a loaded machine that is
what keeps the path's five thread wake-ups per sample off the run queue. See
docs/realtime.md.
"""
import gc
import os
import threading
import time

import numpy as np

# Head start of the start document: the consumers set up their filter from it, and a nav
# still loading its kernels (0.25 s; 0.9-1.3 s on a loaded machine, begun when it joined)
# takes the document only when they are loaded.
LEAD_S = 1.5
# Pacer.wait's other work (a piece of flight: 25 samples take 2-5 ms on a loaded machine)
# only when at least this much is left before the next sample is due.
IDLE_SLACK_S = 0.008
# SCHED_FIFO priority of the latency path's threads: above every normally scheduled task,
# below the kernel's interrupt threads (50).
FIFO_PRIORITY = 10


class Pacer:
    """Sleeps until each sample's due time (clock and sleep: the monotonic clock's)."""

    def __init__(self, t0_s, lead_s=LEAD_S, clock=time.monotonic, sleep=time.sleep):
        self.t0_s = t0_s
        self.clock, self.sleep = clock, sleep
        self.epoch_unix_s = time.time() + lead_s
        self._epoch_mono = clock() + lead_s

    def document(self):
        """The start document's 'realtime' entry (Deadlines reads it)."""
        return {'epoch_unix_s': self.epoch_unix_s, 't0_s': self.t0_s}

    def wait(self, t_s, idle=None):
        """Return when the sample of sim time t_s is due; before sleeping, call idle() (one
        piece of other work: the bench's next piece of flight) if at least IDLE_SLACK_S are
        left."""
        delay = self._epoch_mono + (t_s - self.t0_s) - self.clock()
        if idle is not None and delay >= IDLE_SLACK_S:
            idle()
            delay = self._epoch_mono + (t_s - self.t0_s) - self.clock()
        if delay > 0:
            self.sleep(delay)


class Deadlines:
    """The nav's latency and missed-deadline count against the bench's schedule; scheduling:
    what the nav ran under (on_the_clock)."""

    def __init__(self, doc, period_s, clock=time.time, scheduling=None):
        self.epoch, self.t0 = doc['epoch_unix_s'], doc['t0_s']
        self.period, self.clock = period_s, clock
        self.scheduling = scheduling
        self._arrival = {}          # seq -> arrival time, until the sample is processed
        self.latency_s = []
        self.missed = 0

    def due(self, t_s):
        return self.epoch + (t_s - self.t0)

    def received(self, seq):
        self._arrival[seq] = self.clock()

    def processed(self, seq, t_s):
        due = self.due(t_s)
        self.latency_s.append(self._arrival.pop(seq) - due)
        if self.clock() - due > self.period:
            self.missed += 1

    def summary(self):
        lat = np.asarray(self.latency_s) * 1e3
        figures = ({'mean': lat.mean(), 'p50': np.median(lat), 'p99': np.percentile(lat, 99),
                    'max': lat.max()} if len(lat) else {})
        return {'samples': len(lat), 'missed_deadlines': self.missed,
                'latency_ms': {k: float(v) for k, v in figures.items()},
                'scheduling': self.scheduling}


def on_the_clock():
    """A process of the latency path, before its run's first deadline: what it holds by
    then (imports, the nav's kernels, the bench's flight) out of the garbage collector's
    reach for good (it stays alive anyway), so that a collection during the run looks only
    at what the run allocates (a full one over the nav's imports took 83 ms); and its
    threads under SCHED_FIFO (prioritise). Returns what they run under."""
    gc.freeze()
    return prioritise(thread_ids())


def off_the_clock():
    """The real-time part of the run is over: this process's threads back under normal
    scheduling (what a process does then, a nav's summary, say, must not hold a core that
    others are waiting for: a run's end under SCHED_FIFO stalled a normal task 0.2 s)."""
    normal_scheduling(thread_ids())


def thread_ids():
    """The ids of this process's threads (none where there is no /proc to list them)."""
    try:
        return {int(tid) for tid in os.listdir('/proc/self/task')}
    except OSError:
        return set()


def zenoh_threads():
    """This process's threads that Python did not start: zenoh's (its router's among them)."""
    return thread_ids() - {t.native_id for t in threading.enumerate()}


def prioritise(tids):
    """The threads tids under SCHED_FIFO at FIFO_PRIORITY, if this process may ask for it
    (root, CAP_SYS_NICE, or an rtprio limit of at least FIFO_PRIORITY: `ulimit -r`); what
    they run under, for the logs. A thread they start inherits it."""
    if not hasattr(os, 'sched_setscheduler'):
        return "normal scheduling (no SCHED_FIFO on this system)"
    if not tids:
        return "normal scheduling (no threads of its own)"
    try:
        for tid in sorted(tids):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            except ProcessLookupError:      # a thread that has ended since it was listed
                pass
    except PermissionError:
        return (f"normal scheduling (SCHED_FIFO {FIFO_PRIORITY} not permitted: root, "
                f"CAP_SYS_NICE or `ulimit -r` >= {FIFO_PRIORITY} gives it)")
    return f"SCHED_FIFO {FIFO_PRIORITY}"


def normal_scheduling(tids):
    """The threads tids back under normal scheduling (those that still exist)."""
    if not hasattr(os, 'sched_setscheduler'):
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:         # ended, or never changed (not permitted)
            pass


def summary_line(doc):
    """One line of a Deadlines summary, for the logs."""
    lat = doc['latency_ms']
    figures = ', '.join(f"{k} {v:.2f}" for k, v in lat.items()) or 'none'
    scheduling = f" (nav under {doc['scheduling']})" if doc.get('scheduling') else ''
    return (f"real time: latency ms {figures}; {doc['missed_deadlines']} of {doc['samples']} "
            f"samples missed their deadline{scheduling}")
