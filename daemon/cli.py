"""What the command-line tools share: usage errors as one line with where to look next, exit 2."""

from __future__ import annotations

import argparse
import re
import sys
from typing import NoReturn

EX_USAGE = 2


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, ending in where to read more,
    and exit status 2 (argparse's own prints the whole usage block first)."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: {message} (see {self.prog} --help)\n")
        sys.exit(EX_USAGE)


def zenoh_reason(err: Exception) -> str:
    """zenoh's error in words, without the Rust source locations it carries (``at .../tcp.rs:61.``)."""
    text = " ".join(str(err).split()) or type(err).__name__
    text = re.sub(r"\s*\bat\s+\S+\.rs:\d+\.?", "", text)
    return text.replace("[", "").replace("]", "").strip(" .:") or type(err).__name__
