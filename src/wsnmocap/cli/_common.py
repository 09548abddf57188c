"""What every subcommand shares."""

#: click context settings of every command: -h as well as --help, wide help text.
CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
