from tvflow._cli import main

raise SystemExit(main())
