"""The ``fsmc`` command line, the top layer: it may import every package of the project.

:mod:`fsmc_cli.cli` parses the arguments of ``fsmc simulate | codegen | verify | report |
campaign | tune`` and maps every outcome to an exit code; ``python -m fsmc_cli`` runs it
with the working folder taken off ``sys.path``.

Layers, from the bottom up (nothing imports a layer above itself; a test checks it)::

    fsmc_sym.base -> fsmc_sym.blocks -> fsmc_sym.design -> fsmc_sym.model
      -> fsmc_sym.codegen -> fsmc_sym.campaign -> verification -> tuning -> fsmc_cli

May import: :mod:`fsmc_sym`, :mod:`verification`, :mod:`tuning`.
"""
