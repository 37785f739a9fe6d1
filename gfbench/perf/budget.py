"""Where a run's processes spend their CPU and what they wait on (`make bench`, issue 17).

With GFBENCH_BUDGET_DIR set in its environment (gfbench.perf.flytime sets it for the fly it
times; its children inherit it), each bus process keeps a Budget: the CPU its main thread
spends in named sections (`with BUDGET.section('filter'):`), the wall time it spends
blocked (`BUDGET.waited('input', dt)`: a consumer waiting for the bench's samples, the bench
waiting for the consumers' credits) and, at its end (run_process), writes ROLE.json there:
its wall and CPU time, the CPU before its body ran (imports after the fork: a forked
child's CPU count starts at zero), the sections, the rest of the main thread and the
other threads (zenoh's, the lifeline). Without the variable a Budget does nothing but
look at one attribute.

The critical path (`critical_path`): a consumer that waits for input is waiting on the
bench; a bench that waits for credits is waiting on its slowest consumer. The process the
wall time waits on is the one that waits least for others, in proportion to its run.
"""
import json
import os
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path

ENV = 'GFBENCH_BUDGET_DIR'
_OFF = nullcontext()
FLY = 'fly'             # the role fly's own figures are written under


class Budget:
    def __init__(self, directory=None):
        self.directory = Path(directory) if directory else None
        self.sections = {}          # name -> main-thread CPU s
        self.waits = {}             # name -> wall s blocked
        self.started()

    @property
    def on(self):
        return self.directory is not None

    def section(self, name):
        """A context that adds the main thread's CPU inside it to section name (off: a
        shared no-op, a fraction of a microsecond)."""
        return _OFF if self.directory is None else self._timed(name)

    @contextmanager
    def _timed(self, name):
        t = time.thread_time()
        try:
            yield
        finally:
            self.sections[name] = self.sections.get(name, 0.0) + time.thread_time() - t

    def waited(self, name, dt_s):
        if self.directory is not None:
            self.waits[name] = self.waits.get(name, 0.0) + dt_s

    def started(self):
        """The body begins: what came before it (imports, arguments) is 'start'."""
        self._t0 = time.monotonic()
        self._cpu0 = time.process_time()
        self._main0 = time.thread_time()

    def document(self, role, start_cpu_s=None):
        """The figures so far; start_cpu_s if what came before started() was not all
        the process's start."""
        main = time.thread_time()
        cpu = time.process_time()
        body_main = main - self._main0
        counted = sum(self.sections.values())
        return {'role': role, 'wall_s': time.monotonic() - self._t0, 'cpu_s': cpu,
                'start_cpu_s': self._cpu0 if start_cpu_s is None else start_cpu_s,
                'sections_s': {**self.sections, 'rest': max(body_main - counted, 0.0)},
                'other_threads_s': max(cpu - main, 0.0), 'waits_s': self.waits}

    def write(self, role, start_cpu_s=None):
        if self.directory is None:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        (self.directory / f"{role}.json").write_text(
            json.dumps(self.document(role, start_cpu_s)))


BUDGET = Budget(os.environ.get(ENV))


def read_all(directory):
    """{role: document} of the processes that wrote theirs in directory."""
    return {d['role']: d for d in (json.loads(p.read_text())
                                   for p in sorted(Path(directory).glob('*.json')))}


def critical_path(docs):
    """(role, {role: fraction of its wall time spent waiting on others}) of the bus
    processes (fly itself only waits on them)."""
    idle = {role: sum(d['waits_s'].values()) / d['wall_s'] for role, d in docs.items()
            if role != FLY and d['wall_s'] > 0}
    return min(idle, key=idle.get), idle


def summary_line(doc):
    """role CPU split as text: 'nav 2.4 s = start 0.3, filter 1.0, ..., threads 0.2'."""
    parts = [f"start {doc['start_cpu_s']:.2f}"]
    parts += [f"{k} {v:.2f}" for k, v in sorted(doc['sections_s'].items(), key=lambda kv: -kv[1])]
    parts.append(f"threads {doc['other_threads_s']:.2f}")
    waits = ', '.join(f"{k} {v:.1f} s" for k, v in doc['waits_s'].items()) or 'none'
    return f"{doc['role']} {doc['cpu_s']:.2f} s = {', '.join(parts)}; waited {waits}"
