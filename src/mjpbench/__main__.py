"""`python -m mjpbench` (and `torchrun -m mjpbench`) run the CLI."""

from mjpbench.cli import main

if __name__ == "__main__":
    main()
