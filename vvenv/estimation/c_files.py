"""The C sources shipped with the package (``vvenv/estimation/c``), read by the C export and the batch kernel."""

from importlib import resources


def c_file(name: str) -> str:
    """The text of the C file ``name`` of ``vvenv/estimation/c``."""
    return resources.files("vvenv.estimation").joinpath("c", name).read_text()
