"""``python -m lti_microbots``: the command line."""

from .cli.entry import main

raise SystemExit(main())
