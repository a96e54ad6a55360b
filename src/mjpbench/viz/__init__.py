"""Pictures of samples (library side: functions return matplotlib Figures; the CLI saves them)."""
