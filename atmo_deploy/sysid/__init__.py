"""atmo_deploy.sysid."""
