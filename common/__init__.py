"""What every package of the station shares and nothing else: units and the project's exception root.

A leaf: it imports nothing of `calib`, `drivers` or `station`, so all three can import it without importing each
other.
"""
