"""Framework-free foundations: errors, configs, schedules, seeding, return math."""
