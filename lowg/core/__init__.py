"""The infrastructure every room of lowg uses: errors and exit statuses
(:mod:`lowg.core.errors`), atomic writes (:mod:`lowg.core.atomic`), JSON in and out
(:mod:`lowg.core.jsonio`), rig and run ids (:mod:`lowg.core.ids`) and the typed config
fields with their ranges (:mod:`lowg.core.fields`). It imports nothing else of lowg."""
