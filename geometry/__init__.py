"""The ground floor: SE(2) helpers, angles, polygons and closest points, the part's geometry, time units.

Pure numpy and shapely; every other package may import it and it imports none of them.
"""
