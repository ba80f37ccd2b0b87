"""Judging policies: the evaluator and its CLI (``evaluate``), the suite and validation maps
(``suite``), top views and learning curves (``topview``, ``plot``) and ``ship``, which makes a
run's policy the shipped one with its figures."""
