"""The FMU interface layer: build EngineMount.fmu (:mod:`.build`, :mod:`.cache`), read its model
description (:mod:`.description`), drive it through fmpy (:mod:`.driver`) and in a C host
without Python (:mod:`.native_host`). Only the build knows the physics package."""
