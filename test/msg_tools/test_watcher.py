"""Watcher: a tool's own context and node on its own domain; blocking service calls."""

from __future__ import annotations

import threading
import time

import pytest
from std_srvs.srv import Trigger

from msg_tools.watcher import Watcher

pytestmark = pytest.mark.ros


def test_a_service_of_another_watcher_on_the_same_domain_answers(domain_id):
    server, caller = Watcher("server", domain_id), Watcher("caller", domain_id)
    stop = threading.Event()

    def answer(request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = True, "served"
        return response

    server.node.create_service(Trigger, "/watcher_test", answer)
    serving = threading.Thread(target=lambda: [server.spin(0.05) for _ in iter(stop.is_set, True)])
    serving.start()
    try:
        client = caller.node.create_client(Trigger, "/watcher_test")
        result = caller.call_client(client, Trigger.Request(), timeout=20.0)
        assert result is not None and result.success and result.message == "served"
    finally:
        stop.set()
        serving.join()
        caller.close()
        server.close()


def test_call_to_a_missing_service_returns_none_after_the_timeout(domain_id):
    w = Watcher("lonely", domain_id)
    try:
        assert w.context.get_domain_id() == domain_id
        client = w.node.create_client(Trigger, "/nobody_serves_this")
        start = time.monotonic()
        assert w.call_client(client, Trigger.Request(), timeout=0.3) is None
        assert 0.3 <= time.monotonic() - start < 3.0
    finally:
        w.close()
    assert not w.context.ok()
