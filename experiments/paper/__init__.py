"""The scripts behind the figures and tables that the README and the model cards cite."""
