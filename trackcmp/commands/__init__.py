"""One module per ``trackcmp`` sub-command (:mod:`.options`: the options several share); each defines
its command as one typer-decorated function, which :mod:`trackcmp.cli` registers."""
