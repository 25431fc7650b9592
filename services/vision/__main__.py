"""`python -m services.vision`: the same as `morpheus vision`."""
from services.vision.cli import add_arguments, run
from shared.service_cli import service_main

if __name__ == "__main__":
    raise SystemExit(service_main("vision", add_arguments, run))
