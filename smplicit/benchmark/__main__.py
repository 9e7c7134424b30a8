from smplicit.benchmark.cli import main

raise SystemExit(main())
