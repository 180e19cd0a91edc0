"""ehra_ros.ros.attribution: which recorded samples of a loop topic the recorder can attribute."""
from ehra_ros.ros.attribution import ATTRIBUTED, CLEAN, UNATTRIBUTED, LoopTopicAttribution

OWN, ROGUE = bytes([1] * 16), bytes([2] * 16)


def recorder_side():
    marked = []
    return LoopTopicAttribution(lambda stamp, raw: marked.append((stamp, raw))), marked


def test_one_publisher_all_run_marks_nothing_and_holds_only_since_the_last_poll():
    attribution, marked = recorder_side()
    for poll in range(5):
        for k in range(100):
            attribution.on_sample(poll * 100 + k, b'own %d' % (poll * 100 + k))
        assert attribution.on_poll([OWN]) is False
        assert attribution._held == []   # proven the sole publisher's: nothing kept
    assert marked == [] and attribution.state == CLEAN


def test_samples_since_the_last_one_publisher_poll_and_until_the_gid_copy_works_are_marked():
    attribution, marked = recorder_side()
    attribution.on_sample(1, b'own 1')
    attribution.on_poll([OWN])                   # clears 'own 1': before this poll only OWN matched
    attribution.on_sample(2, b'own 2')
    attribution.on_sample(3, b'rogue 3')         # matched after that poll: cannot be told apart
    assert attribution.on_poll([OWN, ROGUE]) is True   # the caller starts the GID copy now
    assert marked == [(2, b'own 2'), (3, b'rogue 3')] and attribution.state == UNATTRIBUTED
    attribution.on_sample(4, b'rogue 4')         # the GID copy has not matched the rogue yet
    attribution.on_foreign_copy(b'rogue 5')      # now it has: it copied rogue 5 ...
    attribution.on_sample(5, b'own 5')
    attribution.on_sample(5, b'rogue 5')         # ... and the plain subscription takes it: done
    assert attribution.state == ATTRIBUTED
    attribution.on_sample(6, b'rogue 6')
    assert attribution.on_poll([OWN, ROGUE]) is False   # said once
    assert marked == [(2, b'own 2'), (3, b'rogue 3'), (4, b'rogue 4'), (5, b'own 5')]
    assert attribution.unattributed == 4


def test_an_unnamed_second_publisher_counts_and_without_a_gid_copy_nothing_after_is_attributed():
    attribution, marked = recorder_side()
    attribution.on_poll([])                      # subscribed before any publisher was listed
    attribution.on_sample(1, b'a')
    assert attribution.on_poll([OWN, ROGUE]) is True
    for k in range(2, 50):                       # no GID copy (the caller could not start one)
        attribution.on_sample(k, b'x%d' % k)
    assert attribution.state == UNATTRIBUTED and len(marked) == 49


def test_the_own_publisher_by_the_producers_name_then_the_announcement_then_who_came_first():
    attribution, _ = recorder_side()
    attribution.on_poll([ROGUE])                 # the rogue was started before the graph
    both = [(OWN, '/controller'), (ROGUE, '/rogue')]
    assert attribution.own_publisher(both, '/controller') == OWN   # the name first: not who came first
    users = [(OWN, '/my_pid_controller'), (ROGUE, '/rogue')]       # a user's controller: its own name
    assert attribution.own_publisher(users, '/controller', announced={'/plant', '/my_pid_controller'}) == OWN
    assert attribution.own_publisher(users, '/controller') == ROGUE   # no name tells: the first one
    twins = [(OWN, '/controller'), (ROGUE, '/controller')]
    assert attribution.own_publisher(twins, '/controller', announced={'/controller'}) == ROGUE
    attribution.on_poll([OWN])                   # the first one left; the controller is alone now
    assert attribution.own_publisher(twins, '/controller') == OWN
    assert attribution.own_publisher([(ROGUE, '/a'), (bytes([3] * 16), '/b')], '/controller') is None
