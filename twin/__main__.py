"""`python -m twin`: the same as `morpheus twin`."""
from shared.service_cli import service_main
from twin.cli import add_arguments, run

if __name__ == "__main__":
    raise SystemExit(service_main("twin", add_arguments, run))
