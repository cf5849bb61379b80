<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="roberts" instantiationToken="{5d1f3c2a-7b9e-4c61-a0d4-3f8e2b6c1a07}"
  description="the Robertson chemical kinetics problem: stiff, three states" generationTool="fmulink tests">
  <ModelExchange modelIdentifier="roberts" needsCompletedIntegratorStep="false"/>
  <DefaultExperiment startTime="0" stopTime="1e8"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="y1" valueReference="1" causality="output" variability="continuous" initial="exact" start="1"/>
    <Float64 name="y2" valueReference="2" causality="output" variability="continuous" initial="exact" start="0"/>
    <Float64 name="y3" valueReference="3" causality="output" variability="continuous" initial="exact" start="0"/>
    <Float64 name="der(y1)" valueReference="4" causality="local" variability="continuous" derivative="1"/>
    <Float64 name="der(y2)" valueReference="5" causality="local" variability="continuous" derivative="2"/>
    <Float64 name="der(y3)" valueReference="6" causality="local" variability="continuous" derivative="3"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="1"/>
    <Output valueReference="2"/>
    <Output valueReference="3"/>
    <ContinuousStateDerivative valueReference="4"/>
    <ContinuousStateDerivative valueReference="5"/>
    <ContinuousStateDerivative valueReference="6"/>
    <InitialUnknown valueReference="1"/>
    <InitialUnknown valueReference="2"/>
    <InitialUnknown valueReference="3"/>
  </ModelStructure>
</fmiModelDescription>
