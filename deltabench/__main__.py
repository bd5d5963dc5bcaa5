from deltabench.app.main import main

raise SystemExit(main())
