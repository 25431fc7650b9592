from morpheus.cli import main

raise SystemExit(main())
