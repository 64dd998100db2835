"""Foundations shared by every layer: errors, size limits, exact decimals, escaping, files.

This is the bottom layer of :mod:`fsmc_sym`. It holds what every other room needs and
nothing that knows about plants, controllers or C:

* :mod:`~fsmc_sym.base.errors` -- the exception classes (each subclasses a builtin);
* :mod:`~fsmc_sym.base.limits` -- every size limit of a design file, in one place;
* :mod:`~fsmc_sym.base.exact` -- decimals as written, as exact rationals (equations.md section 10);
* ``_escape`` (strings into C, Markdown, mathtext, paths), ``_files`` (reading design files,
  output folders), ``_io`` (atomic writes, JSON), ``_signals`` (Ctrl-C / SIGTERM),
  ``_fields`` (table validation helpers), ``_plotting`` (figure helpers).

May import: the standard library and third-party packages only; nothing else of this project.
"""
