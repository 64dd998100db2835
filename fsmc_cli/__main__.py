"""``python -m fsmc_cli``: the ``fsmc`` command (the working folder is taken off sys.path)."""

from fsmc_cli._entry import run

if __name__ == "__main__":  # pragma: no cover
    run(drop_working_folder=True)
