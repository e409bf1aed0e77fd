from ar_relight.cli import main

raise SystemExit(main())
