"""`ehra readme`: check or rewrite the generated sections of README.md and docs/ (numbers from commands)."""
from __future__ import annotations

import sys


def add_parser(sub) -> None:
    readme = sub.add_parser('readme', help="check or rewrite the generated sections of README.md and docs/ (numbers from commands)")
    readme.add_argument('names', nargs='*', metavar='SECTION', help='sections (default: the cheap ones; see --list)')
    mode = readme.add_mutually_exclusive_group()
    mode.add_argument('--check', action='store_true', help='compare the sections with fresh runs; exit 1 with a diff '
                      'if one differs (the default)')
    mode.add_argument('--update', action='store_true', help='rewrite the sections from fresh runs')
    readme.add_argument('--slow', action='store_true', help='with no SECTION: the slow sections too (minutes)')
    readme.add_argument('--list', action='store_true', help='list the sections, their cost and their command')
    readme.add_argument('--suite-time', metavar='LOG', default=None,
                        help='rewrite the suite-time block (README.md) from the output of a clean-clone .ci/run '
                        'and exit')
    readme.add_argument('--update-digests', action='store_true',
                        help='rewrite the pinned digests of the slow sections (cli.section_digests) and exit')
    readme.set_defaults(func=run)


def run(args) -> int:
    """Check (default) or rewrite the README's generated sections."""
    from . import readme_sections, section_digests

    sections = readme_sections.SECTIONS
    if args.suite_time:
        try:
            body = readme_sections.render_suite_time(open(args.suite_time, encoding='utf-8', errors='replace').read())
        except (OSError, ValueError) as exc:
            print(f'ehra readme: error: --suite-time {args.suite_time}: {exc}', file=sys.stderr)
            return 2
        document = readme_sections.replace_section('suite-time', body)
        print(f'rewritten: {document.relative_to(readme_sections.ROOT)} section suite-time')
        return 0
    if args.list:
        for section in sections.values():
            print(f'{section.name:22s} {section.cost:6s} {section.command}')
        return 0
    unknown = [name for name in args.names if name not in sections]
    if unknown:
        print(f'ehra readme: error: unknown section(s) {unknown}; known: {list(sections)}', file=sys.stderr)
        return 2
    if args.update_digests:
        undigested = [name for name in args.names if name not in section_digests.DIGESTS]
        if undigested:
            print(f'ehra readme: error: no digest for {undigested}; digested: {list(section_digests.DIGESTS)}',
                  file=sys.stderr)
            return 2
        for name in args.names or section_digests.DIGESTS:
            path = section_digests.write(name, section_digests.DIGESTS[name]())
            print(f'written: {path.relative_to(readme_sections.ROOT)}')
        return 0
    names = args.names or [s.name for s in sections.values() if s.cost == 'cheap' or args.slow]
    stale = []
    for name in names:
        print(f'ehra readme: {name} ...', file=sys.stderr, flush=True)
        fresh = sections[name].render()
        if args.update:
            document = readme_sections.replace_section(name, fresh)
            print(f'rewritten: {document.relative_to(readme_sections.ROOT)} section {name}')
            if name in section_digests.DIGESTS:     # a slow section and its pinned digest change together
                path = section_digests.write(name, section_digests.DIGESTS[name]())
                print(f'rewritten: {path.relative_to(readme_sections.ROOT)}')
            continue
        diff = readme_sections.difference(name, fresh)
        if diff:
            stale.append(name)
            print(diff)
    if stale:
        print(f'ehra readme: README.md or docs/ differ from fresh output in {", ".join(stale)}: if the change is '
              f'meant, run `ehra readme --update {" ".join(stale)}` and commit the pages with it', file=sys.stderr)
        return 1
    if not args.update:
        print(f'README.md and docs/ sections up to date: {", ".join(names)}')
    return 0
