"""The ``ar-relight`` command line (:mod:`.main`): one module per subcommand, each declaring
its parser (``add_parser``) and running it (``run``); :mod:`.args` holds what their parsers
share and :mod:`.scene` what ``replay`` and ``live`` share. The work itself is the stages'
(``ar_relight.pipeline`` and the rest): a command checks its flags, calls them and prints
what they return."""

from ar_relight.cli.main import build_parser, entry, main

__all__ = ["build_parser", "entry", "main"]
