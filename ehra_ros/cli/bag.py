"""`ehra bag`: bag maintenance."""
from __future__ import annotations


def add_parser(sub) -> None:
    bag = sub.add_parser('bag', help='bag maintenance')
    bag_sub = bag.add_subparsers(dest='bag_command', required=True)
    reindex = bag_sub.add_parser('reindex', help='rebuild a bag whose recorder was killed (keeps the original)')
    reindex.add_argument('bag', metavar='BAG')
    reindex.set_defaults(func=run)


def run(args) -> int:
    from ..offline.bag_tools import reindex_command

    return reindex_command(args.bag)
