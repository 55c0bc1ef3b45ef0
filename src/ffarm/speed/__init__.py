"""Speed measured against peer environments in the same run (``ffarm bench``)."""
