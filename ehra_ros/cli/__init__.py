"""The ``ehra`` command line: ``main`` parses the verb and calls its module.

``main`` (the parser and the dispatch), ``topic_tools`` (``ehra topic``), ``readme_sections``
(``ehra readme``); ``ehra bench`` lives in ``ehra_ros.bench``.  ``python -m ehra_ros.cli`` is ``ehra``.
"""
from .main import build_parser, main

__all__ = ['build_parser', 'main']
