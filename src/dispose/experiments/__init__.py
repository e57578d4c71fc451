"""Top layer: the drivers of the results tables in docs/results.md (``python -m dispose.experiments.<name>``).

They compose methods (pipeline layer) with the evaluation functions (evaluation layer),
so they live above both, beside :mod:`dispose.bench` and :mod:`dispose.cli`.
"""
