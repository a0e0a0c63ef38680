"""atmo_deploy.hil."""
