"""The ``ehra`` command line: ``main`` builds the parser from one module per verb (each with
``add_parser(sub)`` and ``run(args)``: ``sim``, ``sweep``, ``analyze``, ...) and calls the verb's
``run``; ``topic_tools`` and ``readme_sections`` are the logic behind ``ehra topic`` and
``ehra readme``; ``ehra bench`` lives in ``ehra_ros.bench``.  ``python -m ehra_ros.cli`` is ``ehra``.
"""
from .main import build_parser, main

__all__ = ['build_parser', 'main']
