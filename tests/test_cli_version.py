"""`scenepolicy --version` prints the installed package's version and exits 0."""

from importlib.metadata import version

from scenepolicy.cli import main


def test_version_flag(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"scenepolicy {version('scenepolicy')}"
    assert main(["-V"]) == 0
