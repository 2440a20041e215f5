"""``recon bench``: where the time goes, measured in one process, as ratios. Internal."""
