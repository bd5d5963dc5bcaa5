from deltabench.benchmarks.cli import main

raise SystemExit(main())
