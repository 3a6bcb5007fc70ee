"""``python -m benchmarks`` is ``pi-bench``."""

from benchmarks.cli import main

main()
