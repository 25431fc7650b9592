"""`python -m services.actuation`: the same as `morpheus actuation`."""
from services.actuation.cli import add_arguments, run
from shared.service_cli import service_main

if __name__ == "__main__":
    raise SystemExit(service_main("actuation", add_arguments, run))
