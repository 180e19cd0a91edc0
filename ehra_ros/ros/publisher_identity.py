"""Which publisher sent a sample, without DDS security: rcl's message info through ctypes.

rclpy 7.1's ``take_message`` drops the publisher GID from the message info (its dict has the
timestamps and sequence numbers only), and its EventsExecutor cannot call a subscription
callback that takes message info at all (``SystemError: null argument to internal
routine``).  So :class:`SourcedSubscription` is a Waitable holding its own rcl subscription:
the executor (events or default) wakes it, and it takes every waiting sample with
``rcl_take_serialized_message``, whose ``rmw_message_info_t`` carries ``publisher_gid`` (16
bytes in Jazzy, the same bytes the graph API reports as a publisher's ``endpoint_gid``).

This path costs ~10-40 us more per sample than a plain raw subscription (an rclpy Task per
wake-up), so GraphIo uses it only on a topic where a second publisher was matched.  When
the rcl libraries cannot be loaded (an unusual install), :data:`AVAILABLE` is False and
GraphIo drops every sample of such a topic instead.
"""
from __future__ import annotations

import ctypes
import os
import sys

#: rmw_gid_t storage in Jazzy (RMW_GID_STORAGE_SIZE).
GID_SIZE = 16


def _library(name: str):
    for path in (os.path.join(sys.prefix, 'lib', f'lib{name}.so'), f'lib{name}.so'):
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p), ('reallocate', ctypes.c_void_p),
                ('zero_allocate', ctypes.c_void_p), ('state', ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):   # rcutils_uint8_array_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):                 # rmw_gid_t
    _fields_ = [('implementation_identifier', ctypes.c_char_p), ('data', ctypes.c_uint8 * GID_SIZE)]


class _MessageInfo(ctypes.Structure):         # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64), ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


def _bind():
    rcl, rcutils = _library('rcl'), _library('rcutils')
    if rcl is None or rcutils is None:
        return None
    try:
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_SerializedMessage), ctypes.c_size_t,
                                                     ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage),
                                                    ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
    except AttributeError:
        return None
    return rcl, rcutils


_BOUND = _bind()
AVAILABLE = _BOUND is not None


def gid_text(gid: bytes) -> str:
    """A GID as the graph API lists it, in hex."""
    return bytes(gid).hex()


def make_sourced_subscription(node, msg_type, topic: str, qos, callback):
    """A :class:`SourcedSubscription` on ``node`` (added to it as a Waitable)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.type_support import check_is_valid_msg_type
    from rclpy.waitable import NumberOfEntities, Waitable

    rcl, rcutils = _BOUND

    class SourcedSubscription(Waitable):
        """Delivers ``callback(raw CDR bytes, publisher GID bytes)`` for every sample."""

        def __init__(self):
            super().__init__(node.default_callback_group)
            check_is_valid_msg_type(msg_type)
            with node.handle:
                self.impl = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
            self.topic = topic
            self.message = _SerializedMessage()
            allocator = rcutils.rcutils_get_default_allocator()
            if rcutils.rcutils_uint8_array_init(ctypes.byref(self.message), 1024, ctypes.byref(allocator)) != 0:
                raise RuntimeError('cannot allocate a serialized message buffer')
            self.info = _MessageInfo()
            self.index = None

        def __enter__(self):
            self.impl.__enter__()

        def __exit__(self, *exc_info):
            self.impl.__exit__(*exc_info)

        def get_publisher_count(self) -> int:
            return self.impl.get_publisher_count()

        def get_num_entities(self):
            return NumberOfEntities(num_subs=1)

        def add_to_wait_set(self, wait_set):
            self.index = wait_set.add_subscription(self.impl)

        def is_ready(self, wait_set):
            return wait_set.is_ready('subscription', self.index)

        def take_data(self):
            # The callbacks run here, not in execute(): one rclpy Task per wake-up, not per sample.
            message, info = self.message, self.info
            while rcl.rcl_take_serialized_message(self.impl.pointer, ctypes.byref(message), ctypes.byref(info),
                                                  None) == 0:
                callback(ctypes.string_at(message.buffer, message.buffer_length), bytes(info.publisher_gid.data))
            return None

        async def execute(self, taken_data):
            return None

        def destroy(self):
            node.remove_waitable(self)
            self.impl.destroy_when_not_in_use()

    subscription = SourcedSubscription()
    node.add_waitable(subscription)   # (without it no executor waits on it: nothing is ever taken)
    return subscription
