"""Flow control, consumer side: acks go out as often as the run's window needs."""
from gfbench.bus import RunKeys
from gfbench.flow import ACK_EVERY, Acker


class _Session:
    """Stands in for a zenoh session: its one publisher keeps what was put."""

    def __init__(self):
        self.sent = []

    def declare_publisher(self, key, **qos):
        session = self

        class Publisher:
            def put(self, payload):
                session.sent.append((key, payload))
        return Publisher()


def test_progress_made_before_the_start_document_is_acked_when_the_window_is_known():
    # the nav may take samples that overtook the start document before it knows the
    # window; with a window below ACK_EVERY those samples are due an ack at once, else the
    # bench, its window full, waits for it forever
    session = _Session()
    acker = Acker(session, RunKeys('flow-test'), 'nav')
    acker.progress(100, 0.99)
    assert 100 < ACK_EVERY and session.sent == []
    acker.follow({'window': 100})
    assert len(session.sent) == 1 and b'"imu": 100' in session.sent[0][1]
    # and only once: following the same start document again sends nothing new
    acker.follow({'window': 100})
    assert len(session.sent) == 1
    # from then on every window / 4 samples
    acker.progress(124, 1.23)
    acker.progress(125, 1.24)
    assert len(session.sent) == 2 and b'"imu": 125' in session.sent[1][1]
