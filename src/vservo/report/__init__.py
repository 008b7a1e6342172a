"""Reports: figures and tables of vservo results (matplotlib lives here)."""
