"""`python -m fadm_control.tools ...` is `fadm ...`."""

from fadm_control.tools.cli import main

raise SystemExit(main())
