<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="crasher" guid="{5d2b3a61-7c1e-4b7e-9a55-c7a5e0000007}"
  description="segfaults (seed 3), aborts (seed 5) or hangs (seed 7) in fmi2DoStep at t = 0.5 s" generationTool="fmulink tests">
  <CoSimulation modelIdentifier="crasher" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="seed" valueReference="0" causality="parameter" variability="fixed" initial="exact"><Integer start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1"/></Outputs>
  </ModelStructure>
</fmiModelDescription>
