"""safin.planners."""
