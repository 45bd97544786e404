"""The simulator code hash that training caches key on: code changes count, documentation edits do not."""

from __future__ import annotations

from sgm_odometry.datasets.synthetic import code_fingerprint, simulator_code_hash

_SRC = '''"""Module docstring."""

# a comment
def f(x):
    """What f does."""
    return x + 1  # trailing comment


class C:
    """A class."""

    def g(self):
        """Only a docstring."""
'''


def test_documentation_edits_keep_the_fingerprint_and_code_edits_change_it() -> None:
    base = code_fingerprint(_SRC)
    docs = _SRC.replace("Module docstring.", "Another text.").replace("# a comment", "# reworded\n# twice")
    docs = docs.replace('"""What f does."""', '"""What f does,\n    over two lines."""').replace("x + 1", "x+1")
    assert code_fingerprint(docs) == base
    assert code_fingerprint(_SRC.replace("x + 1", "x + 2")) != base
    assert code_fingerprint(_SRC.replace("def g(self):", "def h(self):")) != base
    assert code_fingerprint("def broken(:\n") == "def broken(:\n"  # unparsable text is taken as it is


def test_simulator_code_hash_is_stable() -> None:
    h = simulator_code_hash()
    assert len(h) == 16 and h == simulator_code_hash()
