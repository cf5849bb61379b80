<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="ticker3" instantiationToken="{7a3c1e90-5b2d-4f8e-9c61-2d0b8e4f3a11}"
  description="time events every period, counted in event mode" generationTool="fmulink tests">
  <CoSimulation modelIdentifier="ticker3" canHandleVariableCommunicationStepSize="true" hasEventMode="true"/>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="period" valueReference="1" causality="parameter" variability="fixed" start="0.1"/>
    <Int32 name="n" valueReference="2" causality="output" variability="discrete"/>
    <Float64 name="t_tick" valueReference="3" causality="output" variability="discrete"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
    <Output valueReference="3"/>
    <InitialUnknown valueReference="2"/>
    <InitialUnknown valueReference="3"/>
  </ModelStructure>
</fmiModelDescription>
