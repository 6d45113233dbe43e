<?xml version="1.0"?>
<!-- Brushless DC motor of the Aerosonde model in Beard & McLain, Small Unmanned Aircraft
     (2nd ed.), ch. 4 propulsion model: KV = 145 RPM/V, R = 0.042 ohm, i0 = 1.5 A.
     The pack is 14S (51.8 V) rather than the book's 12S so that level flight at 35 m/s
     is reachable with the spec's parasitic drag CD0 = 0.0424 (the book's nonlinear model
     has no parasitic term). -->
<brushless_dc_motor name="aerosonde_motor">
  <velocityconstant> 145 </velocityconstant>
  <coilresistance> 0.042 </coilresistance>
  <noloadcurrent> 1.5 </noloadcurrent>
  <maxvolts> 51.8 </maxvolts>
</brushless_dc_motor>
