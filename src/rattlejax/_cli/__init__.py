"""rattlejax the command line: parser, study files, commands, demo (private; the public API is rattlejax)."""
