"""The MILP optimal power flow of the droop microgrid: one 5-minute step
(:mod:`nnems.opf.step`), the f_n bands (:mod:`nnems.opf.bands`), the month solved by days
with the SoC carried across (:mod:`nnems.opf.days`), the labels over the operating envelope
(:mod:`nnems.opf.envelope`) and the month's summary (:mod:`nnems.opf.summary`)
(docs/model/opf.md)."""
