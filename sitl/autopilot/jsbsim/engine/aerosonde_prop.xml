<?xml version="1.0"?>
<!-- 20 in propeller of the Aerosonde model, Beard & McLain (2nd ed.) eq. 4.17-4.18:
     C_T(J) = 0.09357 - 0.06044 J - 0.1079 J^2,  C_Q(J) = 0.005230 + 0.004970 J - 0.01664 J^2,
     tabulated here as C_THRUST(J) and C_POWER(J) = 2 pi C_Q(J) (JSBSim's convention). -->
<propeller name="aerosonde_prop">
  <ixx unit="KG*M2"> 0.0025 </ixx>
  <diameter unit="M"> 0.508 </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
        0.00   0.09357
        0.10   0.08645
        0.20   0.07717
        0.30   0.06573
        0.40   0.05213
        0.50   0.03638
        0.60   0.01846
        0.70  -0.00161
        0.80  -0.02384
        0.90  -0.04823
        1.00  -0.07477
        1.20  -0.13433
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
        0.00   0.03286
        0.10   0.03494
        0.20   0.03492
        0.30   0.03282
        0.40   0.02862
        0.50   0.02234
        0.60   0.01396
        0.70   0.00349
        0.80  -0.00907
        0.90  -0.02372
        1.00  -0.04046
        1.20  -0.08022
    </tableData>
  </table>
</propeller>
