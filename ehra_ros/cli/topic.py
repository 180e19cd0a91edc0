"""`ehra topic`: live topics without ros2cli: list, echo, hz."""
from __future__ import annotations

import sys


def add_parser(sub) -> None:
    topic = sub.add_parser('topic', help='live topics without ros2cli: list, echo, hz')
    topic_sub = topic.add_subparsers(dest='topic_command', required=True)
    listing = topic_sub.add_parser('list', help='topics in the graph')
    listing.add_argument('-t', '--show-types', action='store_true')
    listing.add_argument('-v', '--verbose', action='store_true', help='types and publisher/subscriber counts')
    listing.add_argument('--discovery-wait', type=float, default=1.0, metavar='S',
                         help='wall time [s] to discover the graph before listing')
    echo = topic_sub.add_parser('echo', help='print the messages of a topic')
    echo.add_argument('topic')
    echo.add_argument('--once', action='store_true', help='print one message and exit')
    echo.add_argument('--count', type=int, default=0, metavar='N', help='print N messages and exit')
    echo.add_argument('--timeout', type=float, default=10.0, metavar='S',
                      help='wall time [s] to wait for a publisher (and, with --once/--count, the messages)')
    echo.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after S s (0 = Ctrl-C)')
    hz = topic_sub.add_parser('hz', help='average publishing rate of a topic')
    hz.add_argument('topic')
    hz.add_argument('--window', type=int, default=1000, metavar='N', help='messages averaged over')
    hz.add_argument('--clock', choices=('wall', 'sim'), default='wall',
                    help='time base: wall (receipt, steady clock) or sim (latest /clock at receipt)')
    hz.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after S s (0 = Ctrl-C)')
    hz.add_argument('--timeout', type=float, default=10.0, metavar='S', help='wall time [s] to wait for a publisher')
    topic.set_defaults(func=run)


def run(args) -> int:
    from ..ros.messages import MessageTypeError
    from .topic_tools import TopicToolError, topic_echo, topic_hz, topic_list

    try:
        if args.topic_command == 'list':
            topic_list(args.discovery_wait, args.show_types, args.verbose)
        elif args.topic_command == 'echo':
            topic_echo(args.topic, once=args.once, count=args.count, timeout_s=args.timeout,
                       duration_s=args.duration)
        else:
            topic_hz(args.topic, window=args.window, clock=args.clock, duration_s=args.duration,
                     timeout_s=args.timeout)
    except (TopicToolError, MessageTypeError) as exc:
        print(f'ehra topic: error: {exc}', file=sys.stderr)
        return 1
    return 0
