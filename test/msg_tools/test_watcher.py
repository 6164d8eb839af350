"""Watcher: a tool's own context and node on its own domain; blocking service calls."""

from __future__ import annotations

import threading
import time

import pytest
from std_srvs.srv import SetBool, Trigger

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


@pytest.mark.parametrize(("srv_type", "answered"), [(SetBool, True), (Trigger, False)])
def test_an_answer_lost_on_the_way_is_asked_again_only_where_asking_twice_is_safe(
        domain_id, srv_type, answered):
    """The server's first answer is dropped (as rmw_fastrtps drops one whose writer has not
    matched the client's reader yet: "failed to send response (timeout)"). An idempotent
    request (SetBool) is sent again and answered; a Trigger, which may not be done twice, is
    sent once and the call gives up at its timeout."""
    server, caller = Watcher("server", domain_id), Watcher("caller", domain_id)
    stop = threading.Event()
    requests = []

    def answer(request, response):
        requests.append(request)
        response.success = True
        return response

    service = server.node.create_service(srv_type, "/watcher_resend_test", answer)
    send = service.send_response

    def drop_the_first(response, header) -> None:
        if len(requests) > 1:
            send(response, header)

    service.send_response = drop_the_first
    serving = threading.Thread(target=lambda: [server.spin(0.05) for _ in iter(stop.is_set, True)])
    serving.start()
    try:
        client = caller.node.create_client(srv_type, "/watcher_resend_test")
        result = caller.call_client(client, srv_type.Request(), timeout=4.0)
        assert (result is not None and result.success) is answered
        assert len(requests) == (2 if answered else 1), requests
    finally:
        stop.set()
        serving.join()
        caller.close()
        server.close()
