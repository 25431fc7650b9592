"""The `morpheus` command line: one front door to every service, tool and benchmark."""
