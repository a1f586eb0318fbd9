"""The export package's errors sit under ExportError (and SparcError) and keep their builtin bases."""

from sparc.errors import SparcError
from sparc.export import graphs
from sparc.export.errors import ExportError


def test_export_error_is_a_sparc_error_and_a_runtime_error():
    assert issubclass(ExportError, SparcError) and issubclass(ExportError, RuntimeError)


def test_graphs_raises_the_packages_export_error():
    assert graphs.ExportError is ExportError
