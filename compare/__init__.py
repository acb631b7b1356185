"""compare: circulations, drift and displacement statistics, and reports from track files."""
