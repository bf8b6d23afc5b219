"""exo-gym's speed harnesses: what ``exo-gym bench`` runs, in a source checkout only.

This folder is not part of the installed package (``pyproject.toml`` installs ``exo_gym``,
``tuning`` and ``agents``); the package never imports it, and it imports the package.
``exo-gym bench`` (:mod:`exo_gym.cli.bench`) finds it beside the package's folder or on
``sys.path`` and collects one section from each module:

* :mod:`benchmarks.kernel_speed` - ``compile``, ``kernel``, ``python`` and ``ray``;
* :mod:`benchmarks.simd_speed` - ``simd``: the SIMD batch kernel (:mod:`benchmarks.simd`) against
  the scalar C yardstick (:mod:`benchmarks.c_yardstick`, C source ``c_yardstick.c``) and the
  per-episode kernel;
* :mod:`benchmarks.env_speed` - ``env``; :mod:`benchmarks.tuning_speed` - ``tuning``;
  :mod:`benchmarks.export_speed` - ``export``; :mod:`benchmarks.agents_speed` - ``agents``
  (also ``python -m benchmarks.agents_speed``).

:mod:`benchmarks.results` (``python benchmarks/results.py``) is no speed harness: it reruns the
commands behind ``docs/results.md`` and writes that page's tables from their JSON
(:mod:`benchmarks.results_sections`, :mod:`benchmarks.results_tables`,
:mod:`benchmarks.results_sensitivity`).

Their tests are ``tests/benchmarks/``.
"""
