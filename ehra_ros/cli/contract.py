"""`ehra contract`: the graph's topics: type, producer, consumers, stamp, fields."""
from __future__ import annotations

import json


def add_parser(sub) -> None:
    contract_parser = sub.add_parser('contract', help="the graph's topics: type, producer, consumers, stamp, fields")
    contract_parser.add_argument('--update-readme', action='store_true', help="rewrite the README's topic table")
    contract_parser.add_argument('--schema', action='store_true',
                                 help='print the JSON Schema of the announcement on /ehra/run_info (join protocol)')
    contract_parser.add_argument('--sros2-policy', action='store_true',
                                 help='print the SROS2 access-control policy (one enclave per node, the topics the '
                                      'table gives it); an apt ROS 2 install can enforce it, the PyPI build cannot')
    contract_parser.set_defaults(func=run)


def run(args) -> int:
    from ..ros import contract

    if args.schema:
        print(json.dumps(contract.ANNOUNCEMENT_SCHEMA, indent=2))
        return 0
    if args.sros2_policy:
        from ..ros.security_policy import policy_xml

        print(policy_xml(), end='')
        return 0
    table = contract.markdown_table()
    print(table)
    if args.update_readme:
        from ..bench.suite import replace_readme_section

        replace_readme_section(table, contract.README_START, contract.README_END)
        replace_readme_section(contract.schema_markdown(), contract.SCHEMA_START, contract.SCHEMA_END)
    return 0
