from ._cli.cli import main

raise SystemExit(main())
