"""`python -m services.audio2bs`: the same as `morpheus audio2bs`."""
from services.audio2bs.cli import add_arguments, run
from shared.service_cli import service_main

if __name__ == "__main__":
    raise SystemExit(service_main("audio2bs", add_arguments, run))
