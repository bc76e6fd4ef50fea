"""The plant emulator: a virtual top drive and drillstring.

``plant_emulator.params`` describes a string (pure data, shared with the controllers as
the model they are designed on); ``plant_emulator.model`` simulates it.
"""
