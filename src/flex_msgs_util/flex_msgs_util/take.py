"""A raw subscription that no executor waits on: its owner takes the messages in batches.

A subscription callback costs one executor wake-up per message (about 100-200 µs of a core
on this stack's machines, whatever the message). A node that receives thousands of messages
a second and answers none of them, such as the recorder, can instead take what has
arrived every few milliseconds: one wake-up per batch, and the DDS reader history (the
subscription's QoS depth) holds the messages in between.

rclpy has no public callback-less subscription (rclcpp has ``Subscription::take_serialized``
on a subscription in a callback group that no executor gets), so :class:`PolledSubscription`
creates the same ``_rclpy.Subscription`` that ``Node.create_subscription`` creates and keeps
it out of ``node.subscriptions``, which is the list every executor waits on. The take is the
call rclpy's own executor makes (``handle.take_message(msg_type, raw)``). Written by hand
because no kept library offers it.
"""

from __future__ import annotations

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type

__all__ = ["PolledSubscription"]


class PolledSubscription:
    """A raw (serialized CDR) subscription that is read by :meth:`take`, not by a callback.

    It is an endpoint of ``node`` in the ROS graph (``ros2 topic info -v`` lists it under
    the node's name) and matches publishers like any subscription, but no executor spins
    it.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it belongs to (its rcl handle).
    msg_type : type
        The rosidl message class (for the type support; messages stay serialized).
    topic : str
        Topic name, resolved like ``create_subscription``'s.
    qos_profile : rclpy.qos.QoSProfile
        Requested QoS. Its ``depth`` bounds what may arrive between two takes.

    Raises
    ------
    TypeError
        ``qos_profile`` is not a QoSProfile.
    """

    def __init__(self, node, msg_type, topic: str, qos_profile: QoSProfile):
        if not isinstance(qos_profile, QoSProfile):
            raise TypeError(f"qos_profile: expected an rclpy.qos.QoSProfile, got "
                            f"{type(qos_profile).__name__}")
        check_is_valid_msg_type(msg_type)  # also imports the type support, as rclpy does
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos_profile.get_c_qos_profile())
        self.msg_type = msg_type
        self.qos_profile = qos_profile
        self.topic_name = self.handle.get_topic_name()
        self._destroyed = False

    def take(self):
        """The oldest message not yet taken, as ``(bytes, info)``, or None if there is none.

        ``info`` is rmw's message info as a dict (``source_timestamp`` and
        ``received_timestamp`` [ns, system clock], ...).
        """
        if self._destroyed:
            return None
        with self.handle:
            return self.handle.take_message(self.msg_type, True)

    def get_publisher_count(self) -> int:
        """Publishers matched to this subscription."""
        with self.handle:
            return self.handle.get_publisher_count()

    def destroy(self) -> None:
        """Leave the graph (idempotent). Messages not taken are lost."""
        if not self._destroyed:
            self._destroyed = True
            self.handle.destroy_when_not_in_use()
