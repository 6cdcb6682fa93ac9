"""Named scenarios of both papers, their runner and the results page."""
