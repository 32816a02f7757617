"""request_pool.RequestPool (ROS-free, issue #23): bounded admission, answers by the
deadline whatever the work does, exceptions as answers. synthesizers.SynthesizerCache:
a request waits for a pipeline build at most until its deadline (Timeout, stage setup),
the build goes on and serves the next request; a failed build raises its error and is
tried again. Work is gated by events the test
controls; every wait has a generous timeout; no assertion on how fast anything runs
(the one time assertion is a lower bound: a late answer never comes before its due time).
"""

from __future__ import annotations

import threading
import time

import pytest

from unicontact_perception.deadline import Deadline
from unicontact_planner.nodes.request_pool import RequestPool

WAIT = 30.0  # [s] generous bound on every wait of this module


def _gated(release: threading.Event, started: list, value):
    def work(ticket):
        started.append(ticket)
        ticket.stage = "working"
        assert release.wait(WAIT)
        return value
    return work


@pytest.fixture
def pool():
    p = RequestPool(workers=1, queue_size=1, grace_s=0.05, late=lambda t: ("late", t.stage))
    yield p
    p.close()


def test_full_pool_refuses_at_once_and_serves_the_admitted(pool):
    release, started = threading.Event(), []
    first = pool.submit(_gated(release, started, 1), Deadline.after(WAIT))
    second = pool.submit(_gated(release, started, 2), Deadline.after(WAIT))
    assert first is not None and second is not None and pool.capacity == 2
    assert pool.submit(_gated(release, started, 3), Deadline.after(WAIT)) is None  # BUSY
    stats = pool.stats()
    assert stats["busy"] == 1 and stats["in_pool"] == 2 and pool.retry_after_s() > 0
    release.set()
    assert first.wait(WAIT) and second.wait(WAIT)
    assert (first.result, second.result, first.late, second.late) == (1, 2, False, False)
    assert [t.result for t in started] == [1, 2]
    deadline = time.monotonic() + WAIT
    while pool.stats()["in_pool"] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pool.stats()["served"] == 2 and pool.stats()["in_pool"] == 0
    third = pool.submit(lambda t: 3, Deadline.after(WAIT))  # room again
    assert third.wait(WAIT) and third.result == 3


def test_deadline_answers_late_work_and_queued_work_is_skipped(pool):
    release, started = threading.Event(), []
    answers = []
    running = pool.submit(_gated(release, started, "too late"), Deadline.after(0.2))
    waiting = pool.submit(lambda t: pytest.fail("work of an answered request ran"),
                          Deadline.after(0.2))
    for ticket in (running, waiting):
        ticket.add_done_callback(lambda t: answers.append((time.monotonic(), t)))
    assert running.wait(WAIT) and waiting.wait(WAIT)
    assert running.late and running.result == ("late", "working")   # the stage it was in
    assert waiting.late and waiting.result == ("late", "queue")
    for when, ticket in answers:
        assert when >= ticket.answer_by  # never before the deadline + grace
    assert pool.stats()["in_pool"] == 2  # the late work still holds its worker ...
    release.set()                        # ... until it returns; its result is dropped
    deadline = time.monotonic() + WAIT
    while pool.stats()["in_pool"] and time.monotonic() < deadline:
        time.sleep(0.01)
    stats = pool.stats()
    assert stats["late"] == 2 and stats["skipped"] == 1 and stats["in_pool"] == 0
    assert running.result == ("late", "working") and not running.finish("again")


def test_an_exception_is_the_answer(pool):
    def boom(_ticket):
        raise RuntimeError("work crashed")

    ticket = pool.submit(boom, Deadline.after(WAIT))
    assert ticket.wait(WAIT) and isinstance(ticket.error, RuntimeError) and not ticket.late
    assert pool.submit(lambda t: "next", Deadline.after(WAIT)).wait(WAIT)


def test_close_answers_what_is_left():
    p = RequestPool(workers=1, queue_size=2, grace_s=0.0, late=lambda t: "closed")
    release = threading.Event()
    a = p.submit(_gated(release, [], "a"), Deadline.after(WAIT))
    b = p.submit(lambda t: "b", Deadline.after(WAIT))
    p.close(timeout=0.1)
    assert b.done() and b.result == "closed" and a.done()
    release.set()
    assert p.submit(lambda t: "c", Deadline.after(WAIT)) is None


def test_a_build_outlasting_the_deadline_is_a_setup_timeout_and_serves_later(monkeypatch):
    from unicontact_perception.errors import Timeout, UnknownRobot
    from unicontact_planner.nodes import synthesizers
    from unicontact_planner.pipeline import SynthesisConfig

    release, calls = threading.Event(), []

    class FakeSynthesizer:
        def __init__(self, model, config):
            self.robot = model

        def initializer(self, name):
            return None

    def slow_load(robot, frames=None, locked_joints=None):
        calls.append(robot)
        if robot == "no_such_robot":
            raise UnknownRobot("no robot called no_such_robot")
        assert release.wait(WAIT)
        return f"model of {robot}"

    monkeypatch.setattr(synthesizers, "load_robot", slow_load)
    monkeypatch.setattr(synthesizers, "ContactSynthesizer", FakeSynthesizer)
    cache = synthesizers.SynthesizerCache(SynthesisConfig())
    with pytest.raises(Timeout) as info:
        with cache.use("kinova_kg3", deadline=Deadline.after(0.2)):
            pass
    assert info.value.details["stage"] == "setup"
    assert cache.status()["building"] == ["kinova_kg3"]
    release.set()
    with cache.use("kinova_kg3", deadline=Deadline.after(WAIT)) as synth:
        assert synth.robot == "model of kinova_kg3"
        # one request at a time per pipeline: another waits for it until its deadline
        with pytest.raises(Timeout) as info:
            with cache.use("kinova_kg3", deadline=Deadline.after(0.2)):
                pass
        assert info.value.details["stage"] == "queue"
    assert calls == ["kinova_kg3"] and cache.status()["ready"] == ["kinova_kg3"]
    for _ in range(2):  # a failed build raises, and is tried again by the next request
        with pytest.raises(UnknownRobot):
            with cache.use("no_such_robot", deadline=Deadline.after(WAIT)):
                pass
    assert calls.count("no_such_robot") == 2
