"""``python -m lti_microbots``: the command line."""

from .cli import entry as _entry  # light: the heavy imports happen inside main()

_entry.guard_startup()  # Ctrl-C from here on: one line and status 130
raise SystemExit(_entry.main())
