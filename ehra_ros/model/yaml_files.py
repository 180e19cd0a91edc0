"""The one YAML loader for every file a user hands the rig: scenarios, ROS 2 parameter files,
bag metadata.  Pure (PyYAML only, no ROS).

Why not ``yaml.safe_load``: the nodes read their parameter files with rcl's parser
(rcl_yaml_param_parser, libyaml), which reads scalars and refuses constructs differently
from PyYAML (YAML 1.1), so a file could pass our validation and then kill a node, or fail
validation and run fine; and ``safe_load`` expands aliases without bound (a "billion laughs"
file inside allowed keys took 50 s and 3.4 GB before a MemoryError).  This loader:

* refuses files over :data:`MAX_FILE_BYTES` and text that is not UTF-8 (naming the file);
* refuses anchors and aliases (rcl refuses aliases: "Will not support aliasing"), so nothing
  is ever expanded;
* refuses duplicate keys (PyYAML silently keeps the last one; rcl too) and explicit tags
  (``!!float 12`` is a float to PyYAML, an integer to rcl);
* reads plain scalars as rcl's ``get_value`` does (checked against rcl in the tests):
  booleans only ``y Y yes Yes YES true True TRUE on On ON`` and their negatives, integers
  as C ``strtol(s, 0)`` reads the whole scalar (``010`` is 8, ``0x1F`` 31; out of int64
  range falls through to a float), floats as C ``strtod`` reads the whole scalar
  (``1.5e9``, ``1e3``, ``.5``, ``inf``, ``nan``, ``0x1p3``; ``.inf``/``.nan`` spelled as
  YAML does; an overflow or underflow is no float), anything else a string
  (``4_5.0``, ``1_000``, ``0o17``); quoted scalars are always strings;
* parameter files only (``rcl=True``): no null (rcl has none: ``null`` is the string
  'null', an empty value is an error), sequences of one scalar type and not empty,
  no sequence of sequences or of mappings.
"""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import yaml

from .input_files import quotable, read_regular_file, refuse_control_characters
from .parameters import ConfigError

#: Largest YAML file read [bytes]: ours are a few kB, a bag's metadata.yaml tens of kB.
MAX_FILE_BYTES = 1 << 20

_TRUE = {'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'}
_FALSE = {'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF'}
_YAML_SPECIALS = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
_YAML_SPECIALS.update({f'{sign}{word}': (-math.inf if sign == '-' else math.inf)
                       for sign in ('', '+', '-') for word in ('.inf', '.Inf', '.INF')})
# C strtol with base 0 over the whole string (libyaml scalars carry no surrounding blanks).
_STRTOL = re.compile(r'[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)\Z')
# C strtod over the whole string: decimal, hexadecimal, inf/infinity/nan(...).
_STRTOD_DECIMAL = re.compile(r'[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?\Z')
_STRTOD_HEX = re.compile(r'[+-]?0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?[0-9]+)?\Z')
_STRTOD_SPECIAL = re.compile(r'[+-]?(inf|infinity|nan(\([0-9A-Za-z_]*\))?)\Z', re.IGNORECASE)
_INT64 = (-(1 << 63), (1 << 63) - 1)


def rcl_scalar(text: str):
    """A plain (unquoted) scalar as rcl reads it: bool, int, float or str."""
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _STRTOL.match(text):
        sign = -1 if text[0] == '-' else 1
        digits = text.lstrip('+-')
        if digits[:2] in ('0x', '0X'):
            value = sign * int(digits[2:], 16)
        elif len(digits) > 1 and digits[0] == '0':
            value = sign * int(digits, 8)
        else:
            value = sign * int(digits)
        if _INT64[0] <= value <= _INT64[1]:
            return value
    if text in _YAML_SPECIALS:
        return _YAML_SPECIALS[text]
    if _STRTOD_SPECIAL.match(text):
        negative = text[0] == '-'
        value = math.nan if text.lstrip('+-')[:3].lower() == 'nan' else math.inf
        return -value if negative else value
    if _STRTOD_DECIMAL.match(text) or _STRTOD_HEX.match(text):
        value = float.fromhex(text) if _STRTOD_HEX.match(text) else float(text)
        mantissa = re.sub(r'[pPeE].*', '', text.lstrip('+-'))
        nonzero = any(c not in '0.xX' for c in mantissa)
        if math.isinf(value) or (nonzero and abs(value) < sys.float_info.min):
            return text  # strtod sets ERANGE: rcl keeps the string
        return value
    return text


class _Loader(yaml.SafeLoader):
    """SafeLoader without anchors, aliases or duplicate keys, with rcl's scalars."""

    rcl = False
    source = '<yaml>'

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, 'anchor', None) is not None:
            kind = 'alias' if isinstance(event, yaml.AliasEvent) else 'anchor'
            raise ConfigError(f'{self.source}: line {event.start_mark.line + 1}: YAML {kind} '
                              f'{"*" if kind == "alias" else "&"}{event.anchor} refused (anchors and aliases are not '
                              'supported: rcl refuses aliases, and their expansion is unbounded)')
        if getattr(event, 'tag', None) not in (None, '!'):
            raise ConfigError(f'{self.source}: line {event.start_mark.line + 1}: explicit YAML tag {event.tag} refused '
                              '(rcl ignores tags: the value would differ)')
        return super().compose_node(parent, index)

    def construct_plain_or_quoted(self, node):
        """Every scalar without an explicit tag (no implicit YAML 1.1 typing: see the resolver)."""
        if node.style in ("'", '"'):
            return node.value
        if node.value == '' or (not self.rcl and node.value in ('~', 'null', 'Null', 'NULL')):
            if self.rcl:
                raise ConfigError(f'{self.source}: line {node.start_mark.line + 1}: no value (rcl refuses an empty '
                                  'value)')
            return None
        return rcl_scalar(node.value)

    def construct_mapping(self, node, deep=False):
        if not isinstance(node, yaml.MappingNode):
            return super().construct_mapping(node, deep)
        seen = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                raise ConfigError(f'{self.source}: line {key_node.start_mark.line + 1}: a mapping key must be a '
                                  'scalar') from None
            if key in seen:
                raise ConfigError(f'{self.source}: line {key_node.start_mark.line + 1}: duplicate key {key!r} '
                                  f'(first at line {seen[key]})')
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=True)

    def construct_sequence(self, node, deep=False):
        values = super().construct_sequence(node, deep=True)
        if self.rcl:
            line = node.start_mark.line + 1
            if not values:
                raise ConfigError(f'{self.source}: line {line}: empty sequence (rcl cannot type it)')
            if any(isinstance(v, (list, dict)) for v in values):
                raise ConfigError(f'{self.source}: line {line}: a parameter sequence holds scalars only')
            kinds = {type(v) for v in values}
            if len(kinds) > 1:
                raise ConfigError(f'{self.source}: line {line}: a parameter sequence must hold one type (rcl), got '
                                  + ', '.join(sorted(k.__name__ for k in kinds)))
        return values


# No implicit typing (YAML 1.1's int/float/bool/null/timestamp rules): rcl's scalar rules instead.
_Loader.yaml_implicit_resolvers = {}
_Loader.add_constructor('tag:yaml.org,2002:str', _Loader.construct_plain_or_quoted)
_Loader.add_constructor('tag:yaml.org,2002:seq', _Loader.construct_sequence)
_Loader.add_constructor('tag:yaml.org,2002:map', _Loader.construct_mapping)


def read_text(path: str | Path, what: str = 'file') -> str:
    """The UTF-8 text of the regular file ``path`` (at most MAX_FILE_BYTES, no control
    characters); ConfigError naming the file otherwise (``input_files``: FIFOs, devices and
    directories are refused before anything is read)."""
    path = Path(path)
    max_bytes = MAX_FILE_BYTES
    data = read_regular_file(path, max_bytes, what)
    if len(data) > max_bytes:
        raise ConfigError(f'{what} {path} is larger than {max_bytes} bytes: refused')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise ConfigError(f'{what} {path} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})') \
            from None
    refuse_control_characters(text, f'{what} {path}')
    return text


def load_yaml(text: str, source: str, rcl: bool = False):
    """Parse one YAML document by the rules in the module docstring; ConfigError (one line,
    naming ``source``) when it breaks one."""
    refuse_control_characters(text, source)   # PyYAML's reader would raise a traceback's error
    loader = _Loader(text)
    loader.rcl, loader.source = rcl, source
    try:
        return loader.get_single_data()
    except ConfigError:
        raise
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f'line {mark.line + 1}: ' if mark is not None else ''
        problem = getattr(exc, 'problem', None) or str(exc)
        raise ConfigError(f'{source}: {where}not valid YAML ({" ".join(str(problem).split())})') from None
    except RecursionError:
        raise ConfigError(f'{source}: nested too deeply') from None
    finally:
        loader.dispose()


def load_yaml_file(path: str | Path, what: str = 'file', rcl: bool = False):
    """:func:`load_yaml` of a file read by :func:`read_text`."""
    return load_yaml(read_text(path, what), f'{what} {path}', rcl)


def _node_key_matches(key: str, node: str) -> bool:
    """rcl's node-name keys, for a node in the root namespace: '/**', '/**/node', '/node', 'node'."""
    return key in ('/**', f'/**/{node}', f'/{node}', node)


def read_parameter_file(path: str | Path, nodes: tuple[str, ...]) -> dict:
    """The ``ros__parameters`` mapping of a ROS 2 parameter file read by ``nodes`` (all of them
    must take it: its one node-name key must match each, as rcl matches node names).  The
    values are what rcl hands the nodes."""
    data = load_yaml_file(path, 'parameter file', rcl=True)
    if not isinstance(data, dict) or len(data) != 1:
        raise ConfigError(f'parameter file {path} must hold exactly one node section')
    ((key, section),) = data.items()
    if not isinstance(key, str) or not all(_node_key_matches(key, node) for node in nodes):
        readers = ', '.join(nodes)
        shown = repr(key) if quotable(key) else 'with a key that is no node name'
        raise ConfigError(f"parameter file {path} is keyed {shown}, which {'not every one of' if len(nodes) > 1 else ''}"
                          f" the node{'s' if len(nodes) > 1 else ''} reading it ({readers}) matches: rcl would ignore "
                          f"it; key it '/**'" + (f" or '{nodes[0]}'" if len(nodes) == 1 else ''))
    if not isinstance(section, dict) or set(section) != {'ros__parameters'} or \
            not isinstance(section['ros__parameters'], dict):
        raise ConfigError(f'parameter file {path} must hold {key}: ros__parameters: <mapping> and nothing else')
    return dict(section['ros__parameters'])
