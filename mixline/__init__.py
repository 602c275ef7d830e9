"""mixline: vision guidance for a mixed-line inspection cell."""
