"""Lockstep flow control: who is on a run, and how far each consumer has got.

Presence follows the liveliness tokens gfbench/<run>/alive/<role>/<zenoh id>, declared
once a process's subscribers are in place: a token seen means "ready to receive", its
disappearance means "gone". A run takes one process per role: a process whose role is held
is refused (RoleTaken), and the bench ends a run two processes of a role joined at once
(CrowdedRun).

Credits: each consumer acks on gfbench/<run>/ack/<role> how many IMU samples it has
consumed, and finally that it is done with the run; the bench publishes sample k only
while k - min(acks) < window, and leaves only once every consumer is done. Nothing is
lost, and every queue stays bounded however slow the slowest consumer is. See docs/bus.md.
"""
import json
import threading
import time

import zenoh

from gfbench.bus.session import declare_publisher
from gfbench.mavlink.wire import MAX_T_S, valid_json_time
from gfbench.perf.budget import BUDGET

DEFAULT_WINDOW = 2000           # IMU samples: 20 s of flight at 100 Hz
ACK_EVERY = 250                 # a consumer acks at least this often (samples)
EXIT_PEER_LOST = 3              # exit status of a process whose peer left the run
LEAVE_GRACE_S = 1.0             # a consumer's last ack may trail its token's removal
TAKEN_QUERY_S = 5.0             # bound on asking who holds a role (the router answers in ~1 ms)


class PeerLost(RuntimeError):
    """A process this one depends on left the run."""

    def __init__(self, role, what):
        super().__init__(f"the {role} process left the run ({what})")
        self.role = role


class CrowdedRun(RuntimeError):
    """Two processes of one role on a run (a second nav, say): their outputs would mix."""

    def __init__(self, run_id, role, instances):
        super().__init__(f"{len(instances)} {role} processes joined run {run_id} (zenoh ids "
                         f"{', '.join(sorted(instances))}); a run takes one process per role: "
                         f"give the other run an id of its own (--run-id)")


class RoleTaken(RuntimeError):
    """This process's role on the run is held by another process: it does not join."""

    def __init__(self, run_id, role, instances):
        super().__init__(f"run {run_id} already has a {role} process (zenoh id "
                         f"{', '.join(instances)}), so this one does not join it: give this "
                         f"run an id of its own (--run-id)")


def announce(session, keys, role):
    """Declare this process's liveliness token on the run (having claimed the role:
    Presence). The key holds the session's zenoh id because zenoh merges the tokens of one
    key: a second nav on the same key would be invisible, and so would the first one's
    death while the second lives."""
    return session.liveliness().declare_token(keys.alive(role, str(session.info.zid())))


def _claim(session, keys, role):
    """RoleTaken if another process holds role on the run already: a process started with
    a run id in use is refused, and that run goes on (two starting at once both find the
    role free, and meet CrowdedRun instead)."""
    holders = [str(reply.ok.key_expr).rsplit('/', 1)[-1] for reply in
               session.liveliness().get(keys.alive(role, '*'), timeout=TAKEN_QUERY_S)
               if reply.ok is not None]
    if holders:
        raise RoleTaken(keys.run_id, role, sorted(holders))


class Presence:
    """The roles whose liveliness tokens are present on a run, those that left, and those
    more than one process has joined as."""

    def __init__(self, session, keys, on_change=None, claim=None):
        """claim: this process's role, which must be free (else RoleTaken). Asked before
        subscribing: a liveliness query made just after a liveliness subscriber was
        declared on the same session found no tokens (measured, zenoh 1.10)."""
        if claim:
            _claim(session, keys, claim)
        self._cond = threading.Condition()
        self.run_id = keys.run_id
        self.present, self.left = set(), set()
        self.crowded = {}           # role -> the zenoh ids of its processes, once two or more
        self._instances = {}        # role -> the zenoh ids of its processes present
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(keys.alive('*', '*'),
                                                            self._on_token, history=True)

    def _on_token(self, sample):
        role, instance = str(sample.key_expr).rsplit('/', 2)[-2:]
        with self._cond:
            here = self._instances.setdefault(role, set())
            if sample.kind == zenoh.SampleKind.PUT:
                here.add(instance)
                if len(here) > 1:
                    self.crowded.setdefault(role, set()).update(here)
            else:
                here.discard(instance)
                self.left.add(role)
            self.present = {r for r, ids in self._instances.items() if ids}
            self._cond.notify_all()
        if self._on_change:
            self._on_change(role, sample.kind == zenoh.SampleKind.PUT)

    def wait_for(self, roles, log=None):
        """Block until every role is present (saying once, to log, who is awaited); raise
        PeerLost if one leaves meanwhile."""
        with self._cond:
            while True:
                self.check(roles)
                missing = sorted(set(roles) - self.present)
                if not missing:
                    return
                if log:
                    log(f"waiting for {', '.join(missing)} to join the run")
                    log = None
                self._cond.wait()

    def here(self, roles):
        """Whether every role is present (without waiting)."""
        with self._cond:
            return self.present.issuperset(roles)

    def check(self, roles):
        """Raise PeerLost if any of roles has left."""
        gone = sorted(self.left & set(roles))
        if gone:
            raise PeerLost(gone[0], "its liveliness token went away")

    def check_alone(self):
        """Raise CrowdedRun if any role has had two processes on the run at once."""
        with self._cond:
            for role, instances in sorted(self.crowded.items()):
                raise CrowdedRun(self.run_id, role, instances)

    def undeclare(self):
        self._sub.undeclare()


class Credits:
    """Bench side: blocks publishing until every consumer is within a window of the bench."""

    def __init__(self, session, keys, consumers, window=DEFAULT_WINDOW):
        if window < 1:
            raise ValueError(f"flow-control window {window}: expected >= 1 sample")
        self.consumers, self.window = tuple(consumers), window
        self.acked = {role: 0 for role in self.consumers}
        self.done = set()
        self._left_at = {}
        self._cond = threading.Condition()
        self.presence = Presence(session, keys, lambda role, here: self._wake(), claim='bench')
        self._sub = session.declare_subscriber(keys.ack('*'), self._on_ack)

    def _on_ack(self, sample):
        role = str(sample.key_expr).rsplit('/', 1)[-1]
        if role not in self.acked:
            return
        try:
            ack = parse_ack(sample.payload.to_bytes())
        except ValueError:
            return                  # not an ack: ignored, the next good one counts
        with self._cond:
            self.acked[role] = max(self.acked[role], ack['imu'])
            if ack['done']:
                self.done.add(role)
            self._cond.notify_all()

    def _wake(self):
        with self._cond:
            self._cond.notify_all()

    def consumers_here(self):
        return self.presence.here(self.consumers)

    def wait_for_consumers(self, log=None):
        self.presence.wait_for(self.consumers, log)
        self.presence.check_alone()

    def allows(self, k):
        """True if sample k may be published now."""
        return k - min(self.acked.values(), default=k) < self.window

    def wait(self, k):
        """Return once sample k may be published; CrowdedRun if a role has two processes
        (checked at every call and while waiting: a second nav may join at any time)."""
        self.presence.check_alone()
        self._wait_until(lambda: self.allows(k))

    def wait_done(self):
        """Return once every consumer is done with the run (so it has all it will get)."""
        self._wait_until(lambda: self.done.issuperset(self.consumers))

    def _wait_until(self, ok):
        if ok():
            return
        t = time.monotonic()
        try:
            self._wait_locked(ok)
        finally:
            BUDGET.waited('credits', time.monotonic() - t)

    def _wait_locked(self, ok):
        with self._cond:
            while not ok():
                self._check_left()
                self.presence.check_alone()     # (a token's arrival wakes this wait)
                self._cond.wait(0.5)

    def _check_left(self):
        """PeerLost for a consumer gone without being done. Its final ack and its token's
        removal travel separately, so one that just left gets LEAVE_GRACE_S for the ack."""
        now = time.monotonic()
        for role in sorted((self.presence.left & set(self.consumers)) - self.done):
            if now - self._left_at.setdefault(role, now) > LEAVE_GRACE_S:
                raise PeerLost(role, "its liveliness token went away before it was done")

    def close(self):
        self._sub.undeclare()
        self.presence.undeclare()


def parse_ack(payload):
    """An ack document {'imu': samples consumed, 't_s': sim time, 'done': bool}."""
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"not a JSON ack: {e}") from None
    if not isinstance(doc, dict) or type(doc.get('imu')) is not int \
            or not isinstance(doc.get('done'), bool) or not valid_json_time(doc.get('t_s')):
        raise ValueError("expected a JSON ack {'imu': <int>, 't_s': <sim time, s, "
                         f"0 <= t < {MAX_T_S:g}, or null>, 'done': <bool>}}")
    return doc


class Acker:
    """Consumer side: publishes its progress at least every ACK_EVERY samples."""

    def __init__(self, session, keys, role, every=ACK_EVERY):
        self._pub = declare_publisher(session, keys.ack(role))
        self.every, self._last = every, 0
        self._progress = (0, None)      # the latest progress reported: (samples, t_s)

    def follow(self, start_doc):
        """Ack often enough for the run's window (its start document): a window smaller
        than ACK_EVERY would otherwise never see an ack and stall the bench. Progress made
        before (samples that overtook the start document) is acked now if the new interval
        says it is due: the bench may be waiting for exactly that ack, sending nothing more."""
        self.every = max(1, min(self.every, start_doc['window'] // 4))
        self.progress(*self._progress)

    def progress(self, n, t_s):
        self._progress = (n, t_s)
        if n - self._last >= self.every:
            self.send(n, t_s)

    def send(self, n, t_s, done=False):
        self._pub.put(json.dumps({'imu': n, 't_s': t_s, 'done': done}).encode())
        self._last = n
