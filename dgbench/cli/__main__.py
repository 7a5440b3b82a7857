"""`python -m dgbench.cli`: the same as `dgbench`."""

from . import main

main()
