"""The fast Float64MultiArray reader against rosbags' full CDR deserialization."""
import pytest
from rosbags.typesys import Stores, get_typestore

from ehra_ros import topics

STORE = get_typestore(Stores.ROS2_JAZZY)
Array = STORE.types['std_msgs/msg/Float64MultiArray']
Layout = STORE.types['std_msgs/msg/MultiArrayLayout']
Dimension = STORE.types['std_msgs/msg/MultiArrayDimension']


def serialized(label: str, values, little_endian=True) -> bytes:
    import numpy as np

    message = Array(layout=Layout(dim=[Dimension(label=label, size=len(values), stride=len(values))], data_offset=0),
                    data=np.array(values, dtype=float))
    if little_endian:
        return bytes(STORE.serialize_cdr(message, Array.__msgtype__))
    return bytes(STORE.serialize_cdr(message, Array.__msgtype__, little_endian=False))


@pytest.mark.parametrize('topic', sorted(topics.LAYOUTS))
def test_every_layout_is_read_by_the_fast_path(topic):
    names = topics.LAYOUTS[topic]
    values = [0.25 * i - 1.0 for i in range(len(names))]
    assert topics.trailing_doubles(serialized(','.join(names), values), len(names)) == tuple(values)


@pytest.mark.parametrize('label', ['', 'a', 'ab', 'abc', 'abcd', 'abcde'])  # every alignment of the data
def test_padding_before_the_doubles_is_handled(label):
    assert topics.trailing_doubles(serialized(label, [1.5, 2.5, 3.5]), 3) == (1.5, 2.5, 3.5)


def test_other_forms_fall_back_to_full_deserialization():
    assert topics.trailing_doubles(serialized('x', [1.0, 2.0, 3.0]), 2) is None          # another length
    assert topics.trailing_doubles(serialized('x', [1.0, 2.0], little_endian=False), 2) is None
    assert topics.trailing_doubles(b'\x00\x01\x00\x00', 1) is None                       # too short
