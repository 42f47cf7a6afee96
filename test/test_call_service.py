"""The shared service call resends when a response is lost.

A Fast DDS server drops it when it has not matched the client's response reader within
100 ms.
"""

import pytest
import rclpy
from std_srvs.srv import Trigger

from pms_driver.node_tools import call_service


def test_a_lost_response_is_recovered_by_resending(ros_node):
    node = ros_node.node
    served = []

    def answer(request, response):
        served.append(request)
        response.success, response.message = True, 'second server'
        return response

    # the first server takes the request and is gone before it answers (never spun)
    silent_node = rclpy.create_node('silent_server', context=node.context)
    silent = silent_node.create_service(Trigger, '/flaky', lambda request, response: response)
    client = node.create_client(Trigger, '/flaky')
    assert client.wait_for_service(timeout_sec=10.0)

    def replace_server():
        swap.cancel()
        silent_node.destroy_service(silent)
        node.create_service(Trigger, '/flaky', answer)

    swap = node.create_timer(0.3, replace_server)
    try:
        response = call_service(ros_node.executor, client, Trigger.Request(), timeout=10.0,
                                resend_after=1.0)
    finally:
        silent_node.destroy_node()
    assert response.message == 'second server' and len(served) == 1


def test_no_answer_is_a_timeout_naming_the_service(ros_node):
    silent_node = rclpy.create_node('silent_server', context=ros_node.node.context)
    try:
        silent_node.create_service(Trigger, '/mute', lambda request, response: response)
        client = ros_node.node.create_client(Trigger, '/mute')
        with pytest.raises(TimeoutError, match=r'/mute did not answer within 1 s \(3 requests\)'):
            call_service(ros_node.executor, client, Trigger.Request(), timeout=1.0,
                         resend_after=0.4)
    finally:
        silent_node.destroy_node()
