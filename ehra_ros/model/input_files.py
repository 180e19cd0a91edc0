"""What every reader of a user's file checks before and while reading it (pure, no ROS).

* Only regular files are read: a FIFO, a device, a socket or a directory is refused before
  anything is read from it (opening a FIFO for reading blocks until a writer comes, a device
  can stream forever).  The file is opened non-blocking and checked on its descriptor, so a
  path swapped between the check and the open is caught too.
* Text holding control characters (NUL, ESC, DEL, C1 controls, U+FFFE/U+FFFF, lone
  surrogates: what YAML calls non-printable) is refused naming the line, column and code
  point, never the text around it.
* An error line quotes a key or value of a file only when it looks like one of ours (a short
  identifier): the content of a file that is not a valid input (``/etc/shadow`` given as a
  scenario) is never echoed.
"""
from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from .parameters import ConfigError

_KINDS = ((stat.S_ISDIR, 'a directory'), (stat.S_ISFIFO, 'a FIFO (named pipe)'), (stat.S_ISCHR, 'a character device'),
          (stat.S_ISBLK, 'a block device'), (stat.S_ISSOCK, 'a socket'))
# YAML 1.1's printable set (tab, LF, CR, x20-x7E, x85, xA0-xD7FF, xE000-xFFFD, x10000-x10FFFF).
_NOT_PRINTABLE = re.compile('[^\x09\x0A\x0D\x20-\x7E\x85\xA0-\uD7FF\uE000-\uFFFD\U00010000-\U0010FFFF]')
_QUOTABLE = re.compile(r'[A-Za-z0-9_/*.+-][A-Za-z0-9_./*+-]{0,63}\Z')


def file_kind(mode: int) -> str:
    """'a FIFO (named pipe)', 'a directory', ... or 'not a regular file' for a stat mode that is
    not a regular file's."""
    return next((text for test, text in _KINDS if test(mode)), 'not a regular file')


def refuse_unless_regular(path: str | Path, what: str = 'file') -> None:
    """ConfigError unless ``path`` is (a symbolic link to) a regular file; nothing is opened."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise ConfigError(f'{what} {path} does not exist') from None
    except OSError as exc:
        raise ConfigError(f'{what} {path} cannot be read: {exc.strerror or exc}') from None
    if not stat.S_ISREG(mode):
        raise ConfigError(f'{what} {path} is {file_kind(mode)}, not a regular file: refused')


def read_regular_file(path: str | Path, max_bytes: int, what: str = 'file') -> bytes:
    """Up to ``max_bytes + 1`` bytes of the regular file ``path`` (the caller refuses more);
    ConfigError naming the file when it is missing, unreadable or not a regular file."""
    flags = os.O_RDONLY | getattr(os, 'O_NONBLOCK', 0) | getattr(os, 'O_NOCTTY', 0) | getattr(os, 'O_CLOEXEC', 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ConfigError(f'{what} {path} does not exist') from None
    except IsADirectoryError:
        raise ConfigError(f'{what} {path} is a directory, not a regular file: refused') from None
    except OSError as exc:
        raise ConfigError(f'{what} {path} cannot be read: {exc.strerror or exc}') from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(f'{what} {path} is {file_kind(mode)}, not a regular file: refused')
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 16))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b''.join(chunks)
    except OSError as exc:
        raise ConfigError(f'{what} {path} cannot be read: {exc.strerror or exc}') from None
    finally:
        os.close(fd)


def refuse_control_characters(text: str, source: str) -> None:
    """ConfigError naming the first non-printable character of ``text`` by line, column and
    code point (not the text around it)."""
    match = _NOT_PRINTABLE.search(text)
    if match is None:
        return
    offset = match.start()
    line = text.count('\n', 0, offset) + 1
    column = offset - (text.rfind('\n', 0, offset) + 1) + 1
    raise ConfigError(f'{source}: line {line}, column {column}: control character U+{ord(match.group()):04X} '
                      'refused (a text file of this rig holds printable characters only)')


def quotable(value) -> bool:
    """True when ``value`` may be quoted in an error line: a short identifier-like string, as
    the keys and names of our files are (anything else could be a foreign file's content)."""
    return isinstance(value, str) and bool(_QUOTABLE.match(value))


def describe_keys(keys, noun: str = 'key') -> str:
    """The keys of ``keys`` that may be quoted, and how many others there are, e.g.
    ``'durration', 'x' and 2 other keys``; never a key that :func:`quotable` refuses."""
    keys = list(keys)
    shown = sorted(str(k) for k in keys if quotable(k))
    hidden = len(keys) - len(shown)
    parts = ', '.join(shown)
    if hidden:
        others = f'{hidden} {noun}{"s" if hidden > 1 else ""} not shown (not identifiers)'
        parts = f'{parts} and {others}' if parts else others
    return parts
