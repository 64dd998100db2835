"""``python -m fsmc_cli``: the ``fsmc`` command (the working folder is taken off sys.path)."""

import sys

from fsmc_cli.cli import _drop_working_folder_from_path, main

if __name__ == "__main__":  # pragma: no cover
    _drop_working_folder_from_path()
    sys.exit(main())
