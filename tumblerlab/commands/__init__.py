"""Subcommands of ``tumbler`` that belong to no single package (track-file tools)."""
