"""The ``navwm`` command line: the only place that reads argv, prints or exits."""
