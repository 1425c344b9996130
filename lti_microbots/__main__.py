"""``python -m lti_microbots``: the command line."""

from .cli import main

raise SystemExit(main())
