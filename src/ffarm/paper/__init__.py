"""The reproduction of the paper's Section 5 (``ffarm reproduce``).

:mod:`~ffarm.paper.experiments` defines and runs the closed-loop runs of Figures 3-10,
:mod:`~ffarm.paper.figures` draws the figures, and :mod:`~ffarm.paper.report` computes the
numbers, writes ``report.md`` and ``results.json`` and holds :func:`~ffarm.paper.report.reproduce`,
which does all of it.
"""
